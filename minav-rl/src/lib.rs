//! # minav-rl
//!
//! Offline learning for minav. Under construction: hindsight goal sampling, batch assembly,
//! TD3+BC and fitted Q-evaluation land here (issue "minav-rl"). Nothing is exported yet.
