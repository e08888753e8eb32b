//! The stacked state s_t = [o'_{t-3}, o'_{t-2}, o'_{t-1}, o'_t], with first-frame padding.

use crate::error::{Error, Result};

/// The number of embeddings in a state (the paper's 4).
pub const STACK_LEN: usize = 4;

/// The dataset indices making up the stacked state at index `t` of an episode that starts at
/// `episode_start`, oldest first: `max(t - K + 1 + j, episode_start)` for j = 0..K.
///
/// At an episode's start the missing frames repeat the first frame, and no index ever falls
/// before `episode_start`, so a stack never crosses an episode boundary.
///
/// # Panics
///
/// If `t < episode_start` or `k == 0`.
pub fn stack_indices(t: usize, episode_start: usize, k: usize) -> impl Iterator<Item = usize> {
    assert!(t >= episode_start, "index {t} before its episode start {episode_start}");
    assert!(k > 0, "a stack needs at least one frame");
    (0..k).map(move |j| (t + 1 + j).saturating_sub(k).max(episode_start))
}

/// A running stack of the last K embeddings, for acting online.
///
/// ```
/// use minav_core::FrameStack;
/// let mut stack = FrameStack::new(4, 2)?;
/// stack.push(&[1.0, 0.0])?; // first frame: padded to fill the stack
/// assert_eq!(stack.state(), vec![1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0]);
/// stack.push(&[0.0, 1.0])?;
/// assert_eq!(stack.state(), vec![1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
/// # Ok::<(), minav_core::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct FrameStack {
    k: usize,
    dim: usize,
    /// Ring of `k * dim` values; `head` is the slot of the oldest frame.
    ring: Vec<f32>,
    head: usize,
    filled: bool,
}

impl FrameStack {
    /// An empty stack of `k` embeddings of dimension `dim`.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] if `k` or `dim` is zero.
    pub fn new(k: usize, dim: usize) -> Result<Self> {
        if k == 0 {
            return Err(Error::config("stack_len", k, "must be >= 1"));
        }
        if dim == 0 {
            return Err(Error::config("dim", dim, "must be >= 1"));
        }
        Ok(Self { k, dim, ring: vec![0.0; k * dim], head: 0, filled: false })
    }

    /// Frames in the stack.
    pub fn len(&self) -> usize {
        self.k
    }

    /// Always false: a stack has at least one slot (a frame count of zero is rejected).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The embedding dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// True once a frame has been pushed since the last reset.
    pub fn is_started(&self) -> bool {
        self.filled
    }

    /// Forgets every frame: the next push starts a new episode.
    pub fn reset(&mut self) {
        self.filled = false;
        self.head = 0;
    }

    /// Pushes the newest embedding. The first push after a reset fills every slot with it.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] on a wrong length, [`Error::NonFinite`] on NaN or infinity.
    pub fn push(&mut self, embedding: &[f32]) -> Result<()> {
        if embedding.len() != self.dim {
            return Err(Error::shape("FrameStack::push embedding", self.dim, embedding.len()));
        }
        crate::error::ensure_finite("FrameStack::push embedding", embedding)?;
        if !self.filled {
            for slot in self.ring.chunks_exact_mut(self.dim) {
                slot.copy_from_slice(embedding);
            }
            self.head = 0;
            self.filled = true;
        } else {
            let start = self.head * self.dim;
            self.ring[start..start + self.dim].copy_from_slice(embedding);
            self.head = (self.head + 1) % self.k;
        }
        Ok(())
    }

    /// The state, oldest embedding first, as one flat vector of `k * dim` values.
    ///
    /// Before the first push this is all zeros.
    pub fn state(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.ring.len());
        for j in 0..self.k {
            let slot = (self.head + j) % self.k;
            out.extend_from_slice(&self.ring[slot * self.dim..(slot + 1) * self.dim]);
        }
        out
    }

    /// The newest embedding, if any.
    pub fn latest(&self) -> Option<&[f32]> {
        if !self.filled {
            return None;
        }
        let slot = (self.head + self.k - 1) % self.k;
        Some(&self.ring[slot * self.dim..(slot + 1) * self.dim])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn indices_pad_with_the_first_frame() {
        assert_eq!(stack_indices(10, 10, 4).collect::<Vec<_>>(), vec![10, 10, 10, 10]);
        assert_eq!(stack_indices(11, 10, 4).collect::<Vec<_>>(), vec![10, 10, 10, 11]);
        assert_eq!(stack_indices(13, 10, 4).collect::<Vec<_>>(), vec![10, 11, 12, 13]);
        assert_eq!(stack_indices(20, 10, 4).collect::<Vec<_>>(), vec![17, 18, 19, 20]);
        assert_eq!(stack_indices(0, 0, 4).collect::<Vec<_>>(), vec![0, 0, 0, 0]);
        assert_eq!(stack_indices(2, 0, 1).collect::<Vec<_>>(), vec![2]);
    }

    #[test]
    fn wrong_inputs_are_errors() {
        assert!(FrameStack::new(0, 3).is_err());
        assert!(FrameStack::new(4, 0).is_err());
        let mut s = FrameStack::new(4, 2).unwrap();
        assert!(s.push(&[1.0]).is_err());
        assert!(s.push(&[1.0, f32::NAN]).is_err());
        assert!(!s.is_started());
    }

    proptest! {
        /// The running stack and the index formula agree for every episode length and start.
        #[test]
        fn running_stack_matches_indices(
            start in 0usize..5,
            len in 1usize..20,
            k in 1usize..6,
        ) {
            let dim = 3;
            let frame = |i: usize| vec![i as f32, (i * 2) as f32, 1.0];
            let mut stack = FrameStack::new(k, dim).unwrap();
            for t in start..start + len {
                stack.push(&frame(t)).unwrap();
                let expected: Vec<f32> = stack_indices(t, start, k).flat_map(frame).collect();
                prop_assert_eq!(stack.state(), expected);
                prop_assert_eq!(stack.latest().unwrap(), &frame(t)[..]);
                for i in stack_indices(t, start, k) {
                    prop_assert!(i >= start && i <= t);
                }
            }
            stack.reset();
            stack.push(&frame(99)).unwrap();
            prop_assert_eq!(stack.state(), frame(99).repeat(k));
        }
    }
}
