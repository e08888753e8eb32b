//! The thread count must not change results: TD3+BC updates and FQE fits and scores are the same
//! bits with 1 and 2 threads, at the default-like sizes where the parallel paths engage.

use minav_core::{OfflineAgent, RewardConfig};
use minav_rl::testing_data::line_dataset;
use minav_rl::{
    BatchSampler, EvalPairs, Fqe, FqeConfig, HindsightConfig, HindsightGoalSampler, Normalizer, Td3Bc, Td3BcConfig,
};
use rand::SeedableRng;

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn td3bc_and_fqe_do_not_depend_on_the_thread_count() {
    let d = 32;
    let data = line_dataset(8, 100, d);
    let sampler = HindsightGoalSampler::new(HindsightConfig::default()).unwrap();
    let batches = BatchSampler::new(&data, &sampler, RewardConfig::default()).unwrap();
    let normalizer = Normalizer::fit(data.embeddings.view()).unwrap();
    let pairs = EvalPairs::draw(&batches, &data.embeddings, 256, 3);
    let run = |threads: usize| {
        let mut agent =
            Td3Bc::new(Td3BcConfig { hidden: 256, threads, seed: 2, ..Td3BcConfig::default() }, normalizer.clone())
                .unwrap();
        let mut r = rand::rngs::ChaCha8Rng::seed_from_u64(9);
        for _ in 0..6 {
            let b = batches.sample(256, &mut r).unwrap();
            agent.update(&b, &mut r).unwrap();
        }
        let actions = agent.act_batch(pairs.states.view(), pairs.goals.view()).unwrap();
        let cfg = FqeConfig { hidden: 256, steps: 6, batch_size: 256, threads, seed: 4, ..FqeConfig::default() };
        let mut fqe = Fqe::new(cfg, normalizer.clone()).unwrap();
        fqe.fit(&agent, &batches, &mut |_, _| {}).unwrap();
        let score = fqe.score(&agent, &pairs).unwrap();
        let q = fqe.q(
            pairs.states.as_slice().unwrap(),
            pairs.goals.as_slice().unwrap(),
            actions.as_slice().unwrap(),
            pairs.states.nrows(),
        );
        (bits(actions.as_slice().unwrap()), bits(&q), score.to_bits())
    };
    let (a1, q1, s1) = run(1);
    let (a2, q2, s2) = run(2);
    assert!(a1 == a2, "TD3+BC actions differ between 1 and 2 threads");
    let differing = q1.iter().zip(&q2).filter(|(a, b)| a != b).count();
    assert_eq!(differing, 0, "FQE Q differs at {differing} of {} pairs between 1 and 2 threads", q1.len());
    assert_eq!(s1, s2, "FQE scores differ: {} vs {}", f64::from_bits(s1), f64::from_bits(s2));
}
