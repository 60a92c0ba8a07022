//! Every seed the pipeline uses beyond the config's own comes from [`derive`]: one table of
//! streams, each named after what it draws, from the config seed (or study index) it depends on.
//!
//! Each stream mixes its inputs with its own salt (random streams) or places its scenes in its
//! own range of reset seeds (simulator scenes), so that no two stages see the same scene or the
//! same draws. These are the formulas every committed result was made with: changing one changes
//! every result that depends on it (and makes the sweep's results of it stale only where a
//! fingerprint names the seed; the studies' do not), so add streams rather than edit them.

/// What a seed is for, with the values it derives from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// D_pre's episode `episode`, attempt `attempt`: scenes from `dataset.seed`, 1000 attempts
    /// apart.
    DatasetScene { dataset_seed: u64, episode: usize, attempt: u64 },
    /// Which D_pre episodes `train.seed` holds out for validation.
    ValidationSplit { train_seed: u64 },
    /// The initial weights (and the batch streams) of the `model`-th model `train_all` fits.
    ModelInit { train_seed: u64, model: usize },
    /// Skill-ensemble member `member`'s own batch order, from its model's seed.
    SkillMemberBatches { model_seed: u64, member: usize },
    /// Flat-ensemble member `member`'s own batch order, from its model's seed.
    FlatMemberBatches { model_seed: u64, member: usize },
    /// The Q-function's batches of rewarded transitions, beside the others' (which use the
    /// training seed itself).
    QPositiveBatches { train_seed: u64 },
    /// The hierarchical policy's autonomous rollouts that give Q its failures (ThriftyDAgger++).
    QRollout { train_seed: u64, episode: usize },
    /// Which scenes calibration's perturbed expert episodes jitter to (`gate.seed`).
    CalibrationPerturbedDraws { gate_seed: u64 },
    /// Calibration's perturbed expert episode `episode`, with its drawn `jitter` (0..1000).
    CalibrationPerturbedScene { gate_seed: u64, episode: usize, jitter: u64 },
    /// Calibration's autonomous episode `episode` of the policy alone.
    CalibrationRollout { gate_seed: u64, episode: usize },
    /// A session's own draws (which episodes are perturbed), from `fleet.seed`.
    SessionDraws { fleet_seed: u64 },
    /// Robot `robot`'s episode `episode` of a session.
    SessionScene { fleet_seed: u64, robot: usize, episode: usize },
    /// The simulated operator's own draws within a session (reaction and side-task times around
    /// its medians, its action noise).
    SessionOperatorDraws { fleet_seed: u64 },
    /// The simulator workers of a session (their own noise streams; each episode's scene is
    /// [`Stream::SessionScene`]).
    SessionWorkers { fleet_seed: u64 },
    /// Operator `operator`'s sessions (`fleet.seed` of its jobs): the same across methods and
    /// fleet sizes, so that their results pair up for a paired test.
    OperatorSessions { operator: usize },
    /// Operator `operator`'s own reaction, switch and side-task times, speed and noise: the same
    /// person in every study and training seed.
    OperatorTraits { operator: usize },
    /// The user study's tasks for operator `operator`.
    UserStudyTasks { operator: usize },
    /// The BC study's rollout worker for the policy of training seed `seed`.
    BcWorker { seed: u64 },
    /// The BC policy's own draws (its sampled actions) for training seed `seed`.
    BcDraws { seed: u64 },
    /// The BC study's evaluation scene `rollout`: the same for every policy, none a session's.
    BcEvaluationScene { rollout: usize },
    /// The console's side-task items, from the console session's seed.
    ConsoleSideTask { seed: u64 },
    /// The fleet seed of the practice session before the session of `fleet_seed`: its own
    /// scenes (far from every session's) and draws.
    PracticeSession { fleet_seed: u64 },
    /// The fleet seed of round `round` (from 1) of the continual collection of `fleet_seed`:
    /// scenes of its own, far from every other session's.
    ContinualRound { fleet_seed: u64, round: usize },
}

/// The first reset seed of `pato-train evaluate`'s scenes: far from D_pre's
/// ([`Stream::DatasetScene`]) and from the BC study's ([`Stream::BcEvaluationScene`]).
pub const EVALUATION_SCENES: u64 = 80_000_000;

/// The seed of `stream`.
pub fn derive(stream: Stream) -> u64 {
    use Stream::*;
    match stream {
        DatasetScene { dataset_seed, episode, attempt } => dataset_seed + 1000 * episode as u64 + attempt,
        ValidationSplit { train_seed } => train_seed ^ 0x5eed_5911,
        ModelInit { train_seed, model } => train_seed.wrapping_mul(1_000_003).wrapping_add(model as u64),
        SkillMemberBatches { model_seed, member } => model_seed.wrapping_add(7919 * (member as u64 + 1)),
        FlatMemberBatches { model_seed, member } => model_seed.wrapping_add(104_729 * (member as u64 + 1)),
        QPositiveBatches { train_seed } => train_seed ^ 0x9051,
        QRollout { train_seed, episode } => 900_000 + train_seed * 1000 + episode as u64,
        CalibrationPerturbedDraws { gate_seed } => gate_seed,
        CalibrationPerturbedScene { gate_seed, episode, jitter } => 500_000 + gate_seed * 1000 + episode as u64 + jitter,
        CalibrationRollout { gate_seed, episode } => 600_000 + gate_seed * 1000 + episode as u64,
        SessionDraws { fleet_seed } => fleet_seed ^ 0x5eed_f1ee7,
        SessionScene { fleet_seed, robot, episode } => 7_000_000 + fleet_seed * 100_000 + robot as u64 * 1000 + episode as u64,
        SessionOperatorDraws { fleet_seed } | SessionWorkers { fleet_seed } => fleet_seed,
        OperatorSessions { operator } => 100 + operator as u64,
        OperatorTraits { operator } => 0x0be7_a70e ^ operator as u64,
        UserStudyTasks { operator } => 0x7a5c ^ operator as u64,
        BcWorker { seed } => 9_000 + seed,
        BcDraws { seed } => seed ^ 0xbc,
        BcEvaluationScene { rollout } => 90_000_000 + rollout as u64,
        ConsoleSideTask { seed } => seed ^ 0x0dd_c4a2,
        PracticeSession { fleet_seed } => 10_000 + fleet_seed,
        ContinualRound { fleet_seed, round } => 30_000 + 100 * fleet_seed + round as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The simulator scenes of each stage, at the sizes the committed experiments use.
    fn scenes(stream: impl Fn(usize) -> Stream, n: usize) -> std::ops::RangeInclusive<u64> {
        derive(stream(0))..=derive(stream(n - 1))
    }

    #[test]
    fn the_stages_scenes_do_not_overlap() {
        // Three training seeds, D_pre of up to 400 episodes with 10 attempts, 50 evaluation
        // scenes, 20 Q rollouts, 6 calibration episodes, sessions of 4 robots and up to 99
        // episodes each on operator seeds up to 200, 100 BC rollouts.
        let mut ranges = vec![
            ("D_pre", scenes(|i| Stream::DatasetScene { dataset_seed: 0, episode: i / 10, attempt: (i % 10) as u64 }, 4000)),
            ("evaluation", EVALUATION_SCENES..=EVALUATION_SCENES + 49),
            ("BC evaluation", scenes(|r| Stream::BcEvaluationScene { rollout: r }, 100)),
        ];
        for seed in 0..3 {
            ranges.push(("Q rollouts", scenes(|e| Stream::QRollout { train_seed: seed, episode: e }, 20)));
            ranges.push(("calibration perturbed", derive(Stream::CalibrationPerturbedScene { gate_seed: seed, episode: 0, jitter: 0 })..=derive(Stream::CalibrationPerturbedScene { gate_seed: seed, episode: 5, jitter: 999 })));
            ranges.push(("calibration rollouts", scenes(|e| Stream::CalibrationRollout { gate_seed: seed, episode: e }, 6)));
        }
        let sessions = derive(Stream::SessionScene { fleet_seed: derive(Stream::OperatorSessions { operator: 0 }), robot: 0, episode: 0 })
            ..=derive(Stream::SessionScene { fleet_seed: derive(Stream::OperatorSessions { operator: 100 }), robot: 3, episode: 99 });
        ranges.push(("sessions", sessions));
        let practice = |op| derive(Stream::PracticeSession { fleet_seed: derive(Stream::OperatorSessions { operator: op }) });
        let rounds = |op, round| derive(Stream::ContinualRound { fleet_seed: derive(Stream::OperatorSessions { operator: op }), round });
        ranges.push(("continual rounds", derive(Stream::SessionScene { fleet_seed: rounds(0, 1), robot: 0, episode: 0 })..=derive(Stream::SessionScene { fleet_seed: rounds(100, 8), robot: 3, episode: 99 })));
        ranges.push(("practice sessions", derive(Stream::SessionScene { fleet_seed: practice(0), robot: 0, episode: 0 })..=derive(Stream::SessionScene { fleet_seed: practice(100), robot: 0, episode: 99 })));
        for (i, (a, ra)) in ranges.iter().enumerate() {
            for (b, rb) in &ranges[..i] {
                let overlap = ra.start() <= rb.end() && rb.start() <= ra.end();
                // A stage's own seeds may meet across training seeds (Q rollouts of seed 0 and 1 are
                // 1000 apart, and 20 long); different stages never.
                assert!(!overlap || a == b, "{a} {ra:?} overlaps {b} {rb:?}");
            }
        }
    }
}
