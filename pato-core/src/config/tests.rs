//! The config's loading, validation and error messages.

use super::*;

const GOOD: &str = r#"
name = "blocks"
[env]
name = "blocks"
[dataset]
path = "../datasets/blocks"
episodes = 4
tasks = ["stack_left", "stack_right"]
"#;

#[test]
fn relative_paths_resolve_against_the_config_folder() {
    let c = ExperimentConfig::parse(GOOD, Path::new("/x/experiments/blocks.toml")).unwrap();
    assert_eq!(c.dataset_dir(), Path::new("/x/experiments/../datasets/blocks"));
    assert_eq!(c.dataset.max_attempts, 10);
}

#[test]
fn unknown_key_is_named_with_its_line() {
    let text = GOOD.replace("episodes = 4", "episodes = 4\nepisdoes = 5");
    let err = ExperimentConfig::parse(&text, Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("b.toml"), "{err}");
    assert!(err.contains("episdoes"), "{err}");
    assert!(err.contains("line 8"), "{err}");
}

#[test]
fn wrong_type_is_named_with_its_line() {
    let text = GOOD.replace("episodes = 4", "episodes = \"four\"");
    let err = ExperimentConfig::parse(&text, Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("line 7") && err.contains("episodes"), "{err}");
}

#[test]
fn invalid_values_name_their_key() {
    let text = GOOD.replace("episodes = 4", "episodes = 0");
    let err = ExperimentConfig::parse(&text, Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("dataset.episodes"), "{err}");
    let text = format!("{GOOD}[thriftydagger]\nq_update_steps = 0\n");
    let err = ExperimentConfig::parse(&text, Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("thriftydagger.q_update_steps") && err.contains("at least 1"), "{err}");
    let text = format!("{GOOD}[thriftydagger]\nq_update_steps = 5\n");
    assert_eq!(ExperimentConfig::parse(&text, Path::new("b.toml")).unwrap().thriftydagger.q_update_steps, 5, "a smaller update is allowed");
    let text = GOOD.replace("episodes = 4", "episodes = 4\nexpert_speed = 0");
    let err = ExperimentConfig::parse(&text, Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("dataset.expert_speed"), "{err}");
    let err = ExperimentConfig::parse(&format!("{GOOD}[model]\naction_std_floor = -1\n"), Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("model.action_std_floor"), "{err}");
    let c = ExperimentConfig::parse(GOOD, Path::new("b.toml")).unwrap();
    let err = c.check_tasks(&["stack_left".into()]).unwrap_err().to_string();
    assert!(err.contains("stack_right"), "{err}");
    let err = refused("[operator]\nredirect_subtasks = [\"carry\"]\n");
    assert!(err.contains("operator.redirect_subtasks") && err.contains("reset"), "{err}");
    let text = format!("{GOOD}[operator]\nwrong_branch_correction = \"reset\"\nredirect_subtasks = [\"carry_vegetable\"]\n");
    let c = ExperimentConfig::parse(&text, Path::new("b.toml")).unwrap();
    let err = c.check_subtasks(&["carry_veg".into()]).unwrap_err().to_string();
    assert!(err.contains("operator.redirect_subtasks") && err.contains("carry_vegetable") && err.contains("carry_veg"), "{err}");
    let err = refused("[train]\nseeds = 0\n");
    assert!(err.contains("train.seeds"), "{err}");
}

#[test]
fn a_training_seed_other_than_the_first_trains_beside_it() {
    let mut c = ExperimentConfig::parse(GOOD, Path::new("e/b.toml")).unwrap();
    c.train.seeds = 3;
    assert_eq!(c.training_seeds(), vec![c.train.seed, c.train.seed + 1, c.train.seed + 2]);
    let first = c.for_training_seed(c.train.seed);
    assert_eq!((first.run_dir(), first.reports_dir(), first.train.seeds), (c.run_dir(), c.reports_dir(), 1));
    let second = c.for_training_seed(c.train.seed + 1);
    let name = second.run_dir().file_name().unwrap().to_string_lossy().into_owned();
    assert_eq!(name, format!("{}-seed{}", c.run_dir().file_name().unwrap().to_string_lossy(), c.train.seed + 1));
    assert_eq!(second.run_dir().parent(), c.run_dir().parent());
    assert!(second.reports_dir().starts_with(second.run_dir()), "its calibration plots stay in its run folder");
    assert_eq!(second.train.seed, c.train.seed + 1);
}

/// The error `GOOD` plus `extra` gives.
fn refused(extra: &str) -> String {
    ExperimentConfig::parse(&format!("{GOOD}{extra}"), Path::new("b.toml")).err().unwrap_or_else(|| panic!("accepted:{extra}")).to_string()
}

#[test]
fn by_hand_is_a_rule_only_the_tune_page_records() {
    let err = refused("[gate]\nrule = \"by_hand\"\n");
    assert!(err.contains("gate.rule") && err.contains("gate.gamma and gate.omega"), "{err}");
}

#[test]
fn an_environment_factory_passes_its_options_to_the_worker_and_a_malformed_one_is_refused() {
    let with = |env: &str| GOOD.replace("[env]\nname = \"blocks\"\n", env);
    let c = ExperimentConfig::parse(&with("[env]\nname = \"reacher\"\nfactory = \"pato_sim.adapters.gymnasium:make\"\noptions = { id = \"Reacher-v5\", max_episode_steps = 80 }\n"), Path::new("b.toml")).unwrap();
    let o = c.env.as_ref().unwrap().worker_options(7);
    let (factory, json) = o.factory.expect("a factory");
    assert_eq!((o.env.as_str(), o.seed, factory.as_str()), ("reacher", 7, "pato_sim.adapters.gymnasium:make"));
    assert_eq!(serde_json::from_str::<serde_json::Value>(&json).unwrap(), serde_json::json!({ "id": "Reacher-v5", "max_episode_steps": 80 }));
    assert!(ExperimentConfig::parse(GOOD, Path::new("b.toml")).unwrap().env.unwrap().worker_options(0).factory.is_none());
    for (env, key, words) in [
        ("[env]\nname = \"x\"\nfactory = \"pato_sim.adapters.gymnasium\"\n", "env.factory", "package.module:callable"),
        ("[env]\nname = \"x\"\nfactory = \":make\"\n", "env.factory", "package.module:callable"),
        ("[env]\nname = \"x\"\noptions = { id = \"Reacher-v5\" }\n", "env.options", "env.factory, which is not set"),
    ] {
        let err = ExperimentConfig::parse(&with(env), Path::new("b.toml")).unwrap_err().to_string();
        assert!(err.contains(key) && err.contains(words), "{err}");
    }
}

#[test]
fn unknown_keys_and_values_are_named_by_their_full_path_in_every_section() {
    for (extra, path) in [
        ("[model.subgoal]\nsteps = 10\nstpes = 10\n", "model.subgoal.stpes"),
        ("[fleet]\nepisode_secs = 30.0\n", "fleet.episode_secs"),
        ("[thriftydagger]\nhandback_distance = 0.1\n", "thriftydagger.handback_distance"),
        ("[studies.fleet_scaling]\noperators = 2\noperatrs = 3\n", "studies.fleet_scaling.operatrs"),
        ("[studies.bc]\noperators = 1\nsessions = [{ method = \"pato\", robots = 1, minutes = 1.0 }, { method = \"pato\", robot = 1, minutes = 1.0 }]\n", "studies.bc.sessions[1].robot"),
        ("[studies.user_study]\nmethods = [\"pato\", \"pato_fast\"]\n", "studies.user_study.methods[1]"),
        ("[fleet]\nmethod = \"patoo\"\n", "fleet.method"),
        ("[operator]\nreaction_seconds = \"1\"\n", "operator.reaction_seconds"),
    ] {
        let err = refused(extra);
        assert!(err.contains(&format!("`{path}`")) && err.contains("b.toml") && err.contains("line"), "{extra}: {err}");
    }
}

#[test]
fn fleet_and_thriftydagger_values_out_of_range_are_refused_with_the_key() {
    for (extra, key, why) in [
        ("[fleet]\nepisode_seconds = 0.0\n", "fleet.episode_seconds", "positive"),
        ("[fleet]\nepisode_seconds = inf\n", "fleet.episode_seconds", "positive"),
        ("[fleet]\nepisode_seconds = nan\n", "fleet.episode_seconds", "positive"),
        ("[fleet]\nstop_after_demonstrations = 0\n", "fleet.stop_after_demonstrations", "at least 1"),
        ("[thriftydagger]\ninitial_risk = 1.5\n", "thriftydagger.initial_risk", "[0, 1]"),
        ("[thriftydagger]\ninitial_handback_risk = -0.1\n", "thriftydagger.initial_handback_risk", "[0, 1]"),
        ("[model.skill]\nsteps = 0\n", "model.skill.steps", "at least 1"),
        ("[model.q]\nsteps = 0\n", "model.q.steps", "at least 1"),
        ("[env]\n", "env", ""),
    ] {
        let err = if extra == "[env]\n" { ExperimentConfig::parse(&GOOD.replace("name = \"blocks\"\n[dataset]", "name = \" \"\n[dataset]"), Path::new("b.toml")).unwrap_err().to_string() } else { refused(extra) };
        assert!(err.contains(&format!("`{key}")) && err.contains(why), "{extra}: {err}");
    }
    ExperimentConfig::parse(&format!("{GOOD}[fleet]\nepisode_seconds = 90.0\nstop_after_demonstrations = 3\n"), Path::new("b.toml")).unwrap();
}

#[test]
fn an_out_of_range_value_names_the_line_it_is_set_on() {
    let err = refused("[fleet]\nrobots = 2\nepisode_seconds = -5.0\n");
    assert!(err.contains("b.toml, line 11: `fleet.episode_seconds`"), "{err}");
    let err = refused("[studies.fleet_scaling]\noperators = 2\n[studies.bc]\nsessions = [\n  { method = \"pato\", robots = 1, minutes = 1.0 },\n  { method = \"pato\", robots = 0, minutes = 1.0 },\n]\n");
    assert!(err.contains("line 14: `studies.bc.sessions[1].robots`"), "{err}");
    // A default that conflicts with another key: the line of its section.
    let err = refused("[studies.user_study]\nmax_minutes = 5.0\n");
    assert!(err.contains("line 9: `studies.user_study.tasks_per_operator`"), "{err}");
}

#[test]
fn every_studies_key_is_checked() {
    let scaling = "[studies.fleet_scaling]\noperators = 2\nrobots = [1, 2]\nmethods = [\"unassisted\", \"pato\"]\nminutes = 1.0\n";
    ExperimentConfig::parse(&format!("{GOOD}{scaling}"), Path::new("b.toml")).unwrap();
    let with = |from: &str, to: &str| refused(&scaling.replace(from, to));
    for (err, key, why) in [
        (with("operators = 2", "operators = 0"), "studies.fleet_scaling.operators", "at least 1"),
        (with("robots = [1, 2]", "robots = []"), "studies.fleet_scaling.robots", "at least 1"),
        (with("robots = [1, 2]", "robots = [2, 2]"), "studies.fleet_scaling.robots", "twice"),
        (with("methods = [\"unassisted\", \"pato\"]", "methods = []"), "studies.fleet_scaling.methods", "at least one method"),
        (with("methods = [\"unassisted\", \"pato\"]", "methods = [\"pato\", \"pato\"]"), "studies.fleet_scaling.methods", "`pato` twice"),
        (with("minutes = 1.0", "minutes = -1.0"), "studies.fleet_scaling.minutes", "positive"),
        (with("minutes = 1.0", "minutes = inf"), "studies.fleet_scaling.minutes", "positive"),
        (refused("[studies]\nparallel = 0\n"), "studies.parallel", "at least 1"),
        (refused("[studies]\noperator_spread = nan\n"), "studies.operator_spread", "finite"),
        (refused("[studies]\nskill_spread = -1.0\n"), "studies.skill_spread", "finite"),
        (refused(&format!("{scaling}[studies.operator_calibration]\noperators = 2\nspeeds = [0.2, 0.0]\n")), "studies.operator_calibration.speeds", "(0, 1]"),
        (refused(&format!("{scaling}[studies.operator_calibration]\noperators = 2\nspeeds = [0.2, 0.2]\n")), "studies.operator_calibration.speeds", "twice"),
        (refused(&format!("{scaling}[studies.operator_calibration]\noperators = 0\n")), "studies.operator_calibration.operators", "at least 1"),
        (refused("[studies.operator_calibration]\noperators = 2\n"), "studies.operator_calibration", "one of them must be present"),
        (refused(&format!("{scaling}[studies.sensitivity]\nconstants = []\n")), "studies.sensitivity.constants", "at least one"),
        (refused(&format!("{scaling}[studies.sensitivity]\nconstants = [\"reaction_time\"]\n")), "studies.sensitivity.constants", "reaction_time"),
        (refused(&format!("{scaling}[studies.sensitivity]\nfactors = []\n")), "studies.sensitivity.factors", "at least one"),
        (refused(&format!("{scaling}[studies.sensitivity]\nfactors = [2.0, 2.0]\n")), "studies.sensitivity.factors", "twice"),
        (refused(&format!("{scaling}[studies.sensitivity]\nfactors = [0.0]\n")), "studies.sensitivity.factors", "positive"),
        (refused(&format!("{scaling}[studies.sensitivity]\noperators = 0\n")), "studies.sensitivity.operators", "at least 1"),
        (refused("[studies.sensitivity]\n"), "studies.sensitivity", "fleet_scaling"),
        (refused("[studies.continual]\n"), "studies.continual", "[continual] must be present"),
        (refused("[continual]\n[studies.continual]\noperators = 0\n"), "studies.continual.operators", "at least 1"),
        (refused("[continual]\n[studies.continual]\narms = []\nfirst_seed_arms = []\n"), "studies.continual.arms", "at least one"),
        (refused("[continual]\n[studies.continual]\narms = [\"pato\"]\nfirst_seed_arms = [\"pato\"]\n"), "studies.continual.arms", "twice"),
        (refused("[continual]\npractice_tasks = 1\n"), "continual.practice_tasks", "tasks_per_operator"),
        (refused("[continual]\n[studies.continual]\nhysteresis = 1.0\n"), "studies.continual.hysteresis", "between 0 and 1"),
        (refused("[continual]\n[studies.continual]\nfrom_nothing_rounds = 1\n"), "studies.continual.from_nothing_rounds", "at least 2"),
        (refused("[continual]\nretrain = false\n[studies.continual]\n"), "studies.continual", "retrain = true"),
        (refused("[studies.ablations]\nrobots = 0\n"), "studies.ablations.robots", "at least 1"),
        (refused("[studies.ablations]\nmethods = [\"pato\", \"pato_flat\", \"pato\"]\n"), "studies.ablations.methods", "twice"),
        (refused("[studies.user_study]\ntasks_per_operator = 9\n"), "studies.user_study.tasks_per_operator", "fleet.intended_tasks"),
        (refused("[studies.user_study]\nmax_minutes = 0.0\n"), "studies.user_study.max_minutes", "positive"),
        (refused(&format!("{scaling}[studies.bc]\nseeds = 0\n")), "studies.bc.seeds", "at least 1"),
        (refused("[studies.bc]\n"), "studies.bc.operators", "must be set"),
        (refused(&format!("{scaling}[studies.bc]\nsessions = []\n")), "studies.bc.sessions", "at least one"),
        (refused(&format!("{scaling}[studies.bc]\nsessions = [{{ method = \"pato\", robots = 1, minutes = 1.0, count_matched = 0 }}]\n")), "studies.bc.sessions[0].count_matched", "another session"),
    ] {
        assert!(err.contains(&format!("`{key}`")) && err.contains(why), "{key}: {err}");
    }
}

#[test]
fn the_catch_rate_rule_reads_from_an_inline_table_and_is_checked() {
    let c = ExperimentConfig::parse(&format!("{GOOD}\n[gate]\nrule = {{ catch_rate = 0.8 }}\n"), Path::new("b.toml")).unwrap();
    assert_eq!(c.gate.rule, ThresholdRule::CatchRate(0.8));
    let err = ExperimentConfig::parse(&format!("{GOOD}\n[gate]\nrule = {{ catch_rate = 1.5 }}\n"), Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("gate.rule.catch_rate"), "{err}");
}

const LAB: &str = r#"
name = "lab"
[dataset]
path = "lab_data"
source = "lerobot"
[dataset.features]
state = ["observation.state", "observation.environment_state"]
action = "action"
gripper = "gripper"
eef_pos = "observation.state"
"#;

#[test]
fn a_lab_dataset_needs_its_feature_mapping_and_no_simulator_settings() {
    let c = ExperimentConfig::parse(LAB, Path::new("/x/lab.toml")).unwrap();
    assert!(c.is_lab_dataset() && c.env.is_none());
    let f = c.dataset.features.as_ref().unwrap();
    assert_eq!((f.state.len(), f.action.as_str(), f.gripper.as_deref(), f.eef_pos_start, f.subtask.as_deref()), (2, "action", Some("gripper"), None, None));
    let err = c.simulator("evaluating the policy alone").unwrap_err().to_string();
    assert!(err.contains("`env`") && err.contains("evaluating the policy alone") && err.contains("lab_data"), "{err}");
    let refused = |text: &str| ExperimentConfig::parse(text, Path::new("lab.toml")).err().unwrap_or_else(|| panic!("accepted:\n{text}")).to_string();
    for (text, key, words) in [
        (LAB.replace("source = \"lerobot\"\n", ""), "env", "must be set"),
        (format!("{GOOD}[dataset.features]\nstate = [\"observation.state\"]\naction = \"action\"\neef_pos = \"observation.state\"\n"), "dataset.features", "source = \"lerobot\""),
        (LAB.split("[dataset.features]").next().unwrap().to_string(), "dataset.features", "must be set"),
        (LAB.replace("source = \"lerobot\"", "source = \"lerobot\"\nepisodes = 4"), "dataset.episodes", "brings its own episodes"),
        (LAB.replace("source = \"lerobot\"", "source = \"lerobot\"\nexpert_noise = 0.1"), "dataset.expert_noise", "remove it"),
        (format!("{LAB}[env]\nname = \"blocks\"\n"), "env", "cannot be combined"),
        (format!("{LAB}[studies.ablations]\nrobots = 2\n"), "studies", "simulator"),
        (LAB.replace("eef_pos = \"observation.state\"", "eef_pos = \"observation.eef\""), "dataset.features.eef_pos", "observation.eef"),
        (LAB.replace("gripper = \"gripper\"\n", ""), "dataset.features.gripper", "\"none\""),
        (LAB.replace("state = [\"observation.state\", \"observation.environment_state\"]", "state = []"), "dataset.features.state", "at least one"),
        (LAB.replace("observation.environment_state\"]", "observation.state\"]"), "dataset.features.state", "twice"),
        (format!("{LAB}subtask = \"action\"\n"), "dataset.features.subtask", "label of its own"),
        (format!("{LAB}stat = \"x\"\n"), "dataset.features.stat", "unknown field"),
        (LAB.replace("\"lerobot\"", "\"hdf5\""), "dataset.source", "lerobot"),
    ] {
        let err = refused(&text);
        assert!(err.contains(&format!("`{key}`")) && err.contains(words), "{key}: {err}\n{text}");
    }
    // The generated D_pre's settings serialise as before: the new keys only where set.
    let blocks = serde_json::to_value(ExperimentConfig::parse(GOOD, Path::new("b.toml")).unwrap()).unwrap();
    assert!(blocks["dataset"].get("source").is_none() && blocks["dataset"].get("features").is_none(), "{}", blocks["dataset"]);
    assert_eq!(blocks["env"]["name"], "blocks");
}

#[test]
fn the_committed_experiments_load_with_their_session_protocol() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments");
    let blocks = ExperimentConfig::load(&dir.join("blocks.toml")).unwrap();
    let kitchen = ExperimentConfig::load(&dir.join("kitchen.toml")).unwrap();
    assert_eq!(blocks.operator.wrong_branch_correction, WrongBranchCorrection::Undo);
    assert_eq!(kitchen.operator.wrong_branch_correction, WrongBranchCorrection::Reset);
    assert!(blocks.fleet.max_episode_steps > 120 && kitchen.fleet.max_episode_steps > 300, "longer than the environments' D_pre caps");
    let err = ExperimentConfig::parse(&format!("{GOOD}\n[operator]\nside_task_items_per_look = 0\n"), Path::new("b.toml")).unwrap_err().to_string();
    assert!(err.contains("operator.side_task_items_per_look"), "{err}");
}

#[test]
fn a_recorded_session_as_d_pre_takes_no_generator_settings_and_no_feature_mapping() {
    const SESSION: &str = "name = \"next\"\n[env]\nname = \"blocks\"\n[dataset]\npath = \"collected/s/dataset\"\nsource = \"session\"\n";
    let c = ExperimentConfig::parse(SESSION, Path::new("/x/next.toml")).unwrap();
    assert!(c.is_session_dataset() && !c.is_lab_dataset() && c.dataset.tasks.is_empty());
    let refused = |text: String| ExperimentConfig::parse(&text, Path::new("next.toml")).err().unwrap_or_else(|| panic!("accepted:\n{text}")).to_string();
    for (text, key, words) in [
        (format!("{SESSION}tasks = [\"stack_left\"]\n"), "dataset.tasks", "brings its own episodes and tasks"),
        (format!("{SESSION}seed = 3\n"), "dataset.seed", "remove it"),
        (format!("{SESSION}[dataset.features]\nstate = [\"observation.state\"]\naction = \"action\"\ngripper = \"none\"\neef_pos = \"observation.state\"\n"), "dataset.features", "needs none"),
    ] {
        let err = refused(text);
        assert!(err.contains(&format!("`{key}`")) && err.contains(words), "{key}: {err}");
    }
}
