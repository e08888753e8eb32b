//! # minav-robots
//!
//! Robots for minav. Under construction: the maze simulator, the safety layer, the command
//! streamer and the Go2 and Limo drivers land here (issues "minav-robots part 1" and "part 2").
//! Nothing is exported yet.
