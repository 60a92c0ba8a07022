//! What the trainers read: D_pre split, normalised and cut into windows and transitions.

use super::*;

/// Everything the trainers read: the split, its statistics, windows and transitions.
pub struct TrainingData {
    pub spec: EnvSpec,
    pub norm: Normalizer,
    pub train: Windows,
    pub validation: Windows,
    pub train_transitions: Transitions,
    pub validation_transitions: Transitions,
    pub train_episodes: Vec<usize>,
    pub validation_episodes: Vec<usize>,
}

impl TrainingData {
    pub fn new(config: &ExperimentConfig, dataset: &Dataset) -> Result<Self, Error> {
        Self::from_episodes(config, dataset.spec().clone(), &dataset.demonstrations()?, Some(&dataset.root))
    }

    /// The same from episodes already in memory (e.g. only a session's demonstrations), read
    /// from the dataset at `origin` if they were. Every value the networks would see, raw and
    /// normalised, is finite, or the error names the episode (its index in `episodes`) and frame.
    pub fn from_episodes(config: &ExperimentConfig, spec: EnvSpec, episodes: &[Episode], origin: Option<&std::path::Path>) -> Result<Self, Error> {
        let episodes = &*at_decision_rate(config, &spec, episodes);
        let (train_idx, val_idx) = split_episodes(episodes, config.train.validation_fraction, config.train.seed);
        let pick = |idx: &[usize]| idx.iter().map(|&i| &episodes[i]).collect::<Vec<_>>();
        let (train_eps, val_eps) = (pick(&train_idx), pick(&val_idx));
        let norm = Normalizer::fit(&train_eps, continuous_actions(&spec), spec.gripper, config.model.action_std_floor);
        check_finite(episodes, &norm, &spec, origin)?;
        let (h, l) = (config.model.goal_horizon, config.model.skill_horizon);
        Ok(Self {
            train: Windows::cut(&train_eps, &norm, h, l),
            validation: Windows::cut(&val_eps, &norm, h, l),
            train_transitions: Transitions::from_episodes(&train_eps, &norm),
            validation_transitions: Transitions::from_episodes(&val_eps, &norm),
            spec,
            norm,
            train_episodes: train_idx,
            validation_episodes: val_idx,
        })
    }
}

/// `episodes` as the config's policies learn from them: at one decision per
/// `model.action_repeat` steps (borrowed as they are at one step per decision).
pub fn at_decision_rate<'a>(config: &ExperimentConfig, spec: &EnvSpec, episodes: &'a [Episode]) -> std::borrow::Cow<'a, [Episode]> {
    match config.model.action_repeat {
        1 => std::borrow::Cow::Borrowed(episodes),
        k => std::borrow::Cow::Owned(episodes.iter().map(|e| e.at_decision_rate(k, continuous_actions(spec))).collect()),
    }
}

/// The first value of `episodes` that is not finite as given or once normalised (a finite value
/// far out of the statistics' range can still overflow), as an error naming where it is. Every
/// raw value is checked before any normalised one: a NaN in the statistics' episodes makes every
/// normalised value NaN, and the error must name where it came from.
pub(super) fn check_finite(episodes: &[Episode], norm: &Normalizer, spec: &EnvSpec, origin: Option<&std::path::Path>) -> Result<(), Error> {
    let name = |names: &[String], j: usize| names.get(j).map_or(format!("[{j}]"), |n| format!("`{n}`"));
    let error = |episode, frame, what: String, value| Error::NonFiniteData { origin: origin.map(std::path::Path::to_path_buf), episode, frame, what, value };
    let frames = || episodes.iter().enumerate().flat_map(|(i, e)| e.frames.iter().enumerate().map(move |(t, f)| (i, t, f)));
    for (i, t, f) in frames() {
        if let Some(j) = f.observation.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("observation {}", name(&spec.observation_names, j)), f.observation[j]));
        }
        if let Some(j) = f.action.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("action {}", name(&spec.action_names, j)), f.action[j]));
        }
    }
    let c = norm.continuous_actions();
    let mut out = Vec::new();
    for (i, t, f) in frames() {
        out.clear();
        norm.observation(&f.observation, &mut out);
        if let Some(j) = out.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("normalised observation {}", name(&spec.observation_names, j)), out[j]));
        }
        out.clear();
        norm.continuous_action(&f.action[..c.min(f.action.len())], &mut out);
        if let Some(j) = out.iter().position(|v| !v.is_finite()) {
            return Err(error(i, t, format!("normalised action {}", name(&spec.action_names, j)), out[j]));
        }
    }
    Ok(())
}
