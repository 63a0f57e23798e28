//! Actor ids and seeds of the actors a run starts beside its collection
//! actors: one evaluator, one random baseline and (online) one learned actor
//! per collection actor. Each kind has its own block of ids above every
//! collection actor's, so none can collide with a user's actor (the replay
//! would read two processes with one id as restarts of one actor); a
//! collection actor id inside a block is refused by the run config.
//!
//! The values are those of earlier runs (evaluator `1000 + i`, random
//! `2000 + i`, online `3000 + i`; seeds offset by the same amounts), so a rerun
//! plays the same evaluation episodes.
//!
//! # Layout
//! - [`Companion`] — the kinds, with `actor_id` and `seed`.
//! - [`FIRST_COMPANION_ID`] — the lowest id a companion can have.

/// Ids from here on belong to companions; collection actors stay below.
pub const FIRST_COMPANION_ID: u32 = 1000;
/// Ids per block: at most this many collection actors per run.
const BLOCK: u32 = 1000;

/// An actor a run starts for collection actor `i`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Companion {
    /// Plays the learner's versions deterministically and scores them.
    Evaluator,
    /// Uniform random actions: the floor of the comparison table.
    RandomBaseline,
    /// Follows the learner's policy and adds its data (`stride run --online`).
    Online,
}

impl Companion {
    fn block(self) -> u32 {
        match self {
            Self::Evaluator => FIRST_COMPANION_ID,
            Self::RandomBaseline => FIRST_COMPANION_ID + BLOCK,
            Self::Online => FIRST_COMPANION_ID + 2 * BLOCK,
        }
    }

    /// The companion's actor id for collection actor number `index`; `None`
    /// past a block's end.
    pub fn actor_id(self, index: usize) -> Option<u32> {
        u32::try_from(index).ok().filter(|&i| i < BLOCK).map(|i| self.block() + i)
    }

    /// Its seed, derived from the collection actor's: evaluators by their own
    /// id, the others by their block, so each companion draws its own episodes.
    pub fn seed(self, collection_seed: u64, actor_id: u32) -> u64 {
        let offset = match self {
            Self::Evaluator => actor_id,
            Self::RandomBaseline | Self::Online => self.block(),
        };
        collection_seed.wrapping_add(u64::from(offset))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_do_not_overlap_and_keep_the_earlier_ids_and_seeds() {
        assert_eq!(Companion::Evaluator.actor_id(0), Some(1000));
        assert_eq!(Companion::RandomBaseline.actor_id(2), Some(2002));
        assert_eq!(Companion::Online.actor_id(999), Some(3999));
        assert_eq!(Companion::Online.actor_id(1000), None, "past the block");
        assert_eq!(Companion::Evaluator.seed(8000, 1001), 9001);
        assert_eq!(Companion::RandomBaseline.seed(8000, 2001), 10000);
        assert_eq!(Companion::Online.seed(8000, 3001), 11000);
        let mut ids: Vec<u32> = [Companion::Evaluator, Companion::RandomBaseline, Companion::Online]
            .iter()
            .flat_map(|c| (0..1000).filter_map(move |i| c.actor_id(i)))
            .collect();
        let n = ids.len();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), n, "every companion id is unique");
        assert!(ids.iter().all(|&id| id >= FIRST_COMPANION_ID));
    }
}
