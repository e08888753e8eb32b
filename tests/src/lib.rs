//! Helpers shared by the minav integration tests.
