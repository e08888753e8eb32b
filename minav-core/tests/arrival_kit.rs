//! The built-in arrival tests pass the conformance kit's check, and the check catches a test
//! that breaks the contract.

use std::cell::Cell;

use minav_core::testing::check_arrival_test;
use minav_core::{ArrivalTest, Both, Either, Result, SimilarityArrival};

#[test]
fn the_built_in_tests_pass() {
    let strict = SimilarityArrival { delta_done: 0.9 };
    let loose = SimilarityArrival { delta_done: 0.2 };
    check_arrival_test(&strict, 8, 50).unwrap();
    check_arrival_test(&Both(strict, loose), 8, 50).unwrap();
    check_arrival_test(&Either(strict, loose), 3, 50).unwrap();
    let boxed: Box<dyn ArrivalTest> = Box::new(loose);
    check_arrival_test(&boxed, 2, 10).unwrap();
}

/// Answers yes and no in turn.
struct Flaky(Cell<bool>);

impl ArrivalTest for Flaky {
    fn arrived(&self, _state: &[f32], _goal: &[f32]) -> Result<bool> {
        self.0.set(!self.0.get());
        Ok(self.0.get())
    }
    fn describe(&self) -> String {
        "flaky".into()
    }
}

/// Compares only the first frame with the goal, whatever the lengths.
struct FirstFrame;

impl ArrivalTest for FirstFrame {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        Ok(state.iter().zip(goal).map(|(a, b)| a * b).sum::<f32>() > 0.9)
    }
    fn describe(&self) -> String {
        "first frame".into()
    }
}

#[test]
fn the_check_catches_a_broken_test() {
    assert_eq!(check_arrival_test(&Flaky(Cell::new(false)), 4, 5).unwrap_err().check, "repeatable");
    assert_eq!(check_arrival_test(&FirstFrame, 4, 5).unwrap_err().check, "wrong shape");
    assert_eq!(check_arrival_test(&FirstFrame, 1, 5).unwrap_err().check, "inputs");
}
