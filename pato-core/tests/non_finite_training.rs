//! Training data a network cannot learn from (NaN or infinity as given, or a value so far out of
//! the statistics that normalising overflows) is a typed error naming the episode and frame (and
//! the dataset, where the episodes came from one), never a silent NaN loss.

use std::path::Path;

use pato_core::Error;
use pato_core::config::ExperimentConfig;
use pato_core::data::Episode;
use pato_core::train::{TrainingData, split_episodes};
use pato_sim_bridge::EnvSpec;

mod common;

fn spec() -> EnvSpec {
    common::toy_spec(2, &["left"], &["reach"])
}

fn episode(n: usize) -> Episode {
    let frames = (0..n)
        .map(|i| common::demo_frame(vec![0.1 * i as f32, 0.0], vec![0.01, 1.0], "reach", i + 1 == n))
        .collect();
    Episode { task: "left".into(), seed: None, success: true, frames }
}

fn config() -> ExperimentConfig {
    let text = "name = \"toy\"\n[env]\nname = \"toy\"\n[dataset]\npath = \"data\"\nepisodes = 10\ntasks = [\"left\"]\n[model]\ngoal_horizon = 2\nskill_horizon = 2\n[gate]\ndisagreement_steps = 1\n";
    ExperimentConfig::parse(text, Path::new("/x/toy.toml")).unwrap()
}

#[test]
fn a_nan_or_infinite_value_in_the_training_episodes_is_named_by_episode_and_frame() {
    let config = config();
    let mut episodes: Vec<Episode> = (0..10).map(|_| episode(6)).collect();
    assert!(TrainingData::from_episodes(&config, spec(), &episodes, None).is_ok());
    episodes[7].frames[3].observation[1] = f32::NAN;
    let err = TrainingData::from_episodes(&config, spec(), &episodes, Some(Path::new("/data/session"))).err().expect("refused");
    assert!(matches!(err, Error::NonFiniteData { episode: 7, frame: 3, .. }), "{err:?}");
    let text = err.to_string();
    assert!(text.contains("/data/session: episode 7, frame 3: observation `pos.y` is NaN"), "{text}");
    episodes[7].frames[3].observation[1] = 0.0;
    episodes[2].frames[5].action[0] = f32::INFINITY;
    let text = TrainingData::from_episodes(&config, spec(), &episodes, None).err().expect("refused").to_string();
    assert!(text.starts_with("episode 2, frame 5: action `dx` is inf"), "{text}");
}

#[test]
fn a_finite_value_that_overflows_once_normalised_is_named_too() {
    let config = config();
    let mut episodes: Vec<Episode> = (0..10).map(|_| episode(6)).collect();
    // In a validation episode: the statistics come from the training ones, where pos.y is 0
    // throughout (its spread floored at 0.01), so 1e37 normalises to 1e39, beyond f32.
    let (_, validation) = split_episodes(&episodes, config.train.validation_fraction, config.train.seed);
    let v = validation[0];
    episodes[v].frames[2].observation[1] = 1e37;
    let err = TrainingData::from_episodes(&config, spec(), &episodes, None).err().expect("refused");
    let text = err.to_string();
    assert!(text.contains(&format!("episode {v}, frame 2: normalised observation `pos.y` is inf")), "{text}");
}
