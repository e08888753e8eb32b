//! When the robot has reached its goal.
//!
//! The method declares arrival when the state's similarity to the goal reaches `delta_done`
//! ([`SimilarityArrival`], the default of [`crate::loops::navigate`]). Any other test (a learned
//! classifier, a test that also asks for a LiDAR match, ...) implements [`ArrivalTest`] and is
//! passed to [`crate::loops::navigate_until`].

use crate::error::Result;
use crate::reward::similarity;

/// Decides, at every observation of the navigate loop, whether the robot is at its goal.
pub trait ArrivalTest {
    /// Whether `state` (the stacked embeddings, oldest first, `K * d` values) is at `goal`
    /// (`d` values). Both are finite and of the encoder's dimension when the loop calls it.
    ///
    /// # Errors
    ///
    /// Any error of the test (a shape it cannot handle, a failed model).
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool>;

    /// One line for reports, e.g. `similarity >= 0.8`.
    fn describe(&self) -> String;
}

/// The method's test: S(s_t, g) >= `delta_done` ([`similarity`]: the mean cosine of the stacked
/// frames with the goal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimilarityArrival {
    /// The threshold (0.8 given).
    pub delta_done: f32,
}

impl ArrivalTest for SimilarityArrival {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        Ok(similarity(state, goal)? >= self.delta_done)
    }

    fn describe(&self) -> String {
        format!("similarity >= {}", self.delta_done)
    }
}

/// Arrival when both tests say so (e.g. a learned head and a similarity floor); the second is
/// asked only when the first agrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Both<A, B>(pub A, pub B);

impl<A: ArrivalTest, B: ArrivalTest> ArrivalTest for Both<A, B> {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        Ok(self.0.arrived(state, goal)? && self.1.arrived(state, goal)?)
    }

    fn describe(&self) -> String {
        format!("{} and {}", self.0.describe(), self.1.describe())
    }
}

/// Arrival when either test says so (e.g. a similarity threshold, or a learned head that also
/// accepts views the threshold misses); the second is asked only when the first refuses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Either<A, B>(pub A, pub B);

impl<A: ArrivalTest, B: ArrivalTest> ArrivalTest for Either<A, B> {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        Ok(self.0.arrived(state, goal)? || self.1.arrived(state, goal)?)
    }

    fn describe(&self) -> String {
        format!("{} or {}", self.0.describe(), self.1.describe())
    }
}

impl<T: ArrivalTest + ?Sized> ArrivalTest for &T {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        (**self).arrived(state, goal)
    }

    fn describe(&self) -> String {
        (**self).describe()
    }
}

impl<T: ArrivalTest + ?Sized> ArrivalTest for Box<T> {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        (**self).arrived(state, goal)
    }

    fn describe(&self) -> String {
        (**self).describe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn similarity_test_is_the_threshold_on_the_mean_cosine() {
        let test = SimilarityArrival { delta_done: 0.8 };
        let goal = [1.0, 0.0];
        // Mean cosine of [1,0] and [0.6,0.8] with [1,0]: (1 + 0.6) / 2 = 0.8.
        assert!(test.arrived(&[1.0, 0.0, 0.6, 0.8], &goal).unwrap());
        assert!(!test.arrived(&[1.0, 0.0, 0.5, 0.866], &goal).unwrap());
        assert!(test.arrived(&[1.0, 0.0, 1.0, 0.0], &goal).unwrap());
        assert!(test.arrived(&[1.0, 0.0], &[1.0, 0.0, 0.0]).is_err());
        assert_eq!(test.describe(), "similarity >= 0.8");
        let boxed: Box<dyn ArrivalTest> = Box::new(test);
        assert_eq!(boxed.describe(), "similarity >= 0.8");
        let both = Both(SimilarityArrival { delta_done: 0.7 }, SimilarityArrival { delta_done: 0.9 });
        assert!(!both.arrived(&[1.0, 0.0, 0.6, 0.8], &goal).unwrap(), "0.8 passes the first only");
        assert!(both.arrived(&[1.0, 0.0, 1.0, 0.0], &goal).unwrap());
        assert_eq!(both.describe(), "similarity >= 0.7 and similarity >= 0.9");
        let either = Either(SimilarityArrival { delta_done: 0.9 }, SimilarityArrival { delta_done: 0.7 });
        assert!(either.arrived(&[1.0, 0.0, 0.6, 0.8], &goal).unwrap(), "0.8 passes the second");
        assert!(!either.arrived(&[0.0, 1.0, 0.0, 1.0], &goal).unwrap(), "0 passes neither");
        assert_eq!(either.describe(), "similarity >= 0.9 or similarity >= 0.7");
    }
}
