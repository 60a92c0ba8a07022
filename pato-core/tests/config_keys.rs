//! Every key of both committed experiment configs (and every key they leave at its default, and
//! the optional ones they leave out) is checked: a value of the wrong type, a value out of its
//! range, and an unknown key beside it are each refused with an error naming the key's dotted
//! path (`studies.bc.sessions[1].robots`).

use std::path::Path;

use pato_core::config::ExperimentConfig;
use toml::Value;

#[derive(Debug, Clone)]
enum Seg {
    Key(String),
    Index(usize),
}

/// `studies.bc.sessions[1].robots`.
fn dotted(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) if s.is_empty() => s.push_str(k),
            Seg::Key(k) => {
                s.push('.');
                s.push_str(k);
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

fn get_mut<'a>(v: &'a mut Value, path: &[Seg]) -> &'a mut Value {
    path.iter().fold(v, |v, seg| match seg {
        Seg::Key(k) => v.get_mut(k.as_str()).unwrap(),
        Seg::Index(i) => v.get_mut(*i).unwrap(),
    })
}

/// Every value (leaves, arrays and tables) with its path, parents before children.
fn walk(v: &Value, path: &mut Vec<Seg>, out: &mut Vec<(Vec<Seg>, Value)>) {
    if !path.is_empty() {
        out.push((path.clone(), v.clone()));
    }
    match v {
        Value::Table(t) => {
            for (k, child) in t {
                path.push(Seg::Key(k.clone()));
                walk(child, path, out);
                path.pop();
            }
        }
        Value::Array(items) => {
            for (i, child) in items.iter().enumerate() {
                path.push(Seg::Index(i));
                walk(child, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

/// The config as the program reads it, every default written out, plus the optional keys the
/// file leaves unset (with a valid value), so that those are walked too.
fn full(path: &Path) -> Value {
    let config = ExperimentConfig::load(path).unwrap();
    let mut v: Value = toml::from_str(&toml::to_string(&config).unwrap()).unwrap();
    // `env.options` is left out: its keys are the factory's own keyword arguments, which the
    // factory checks when the worker starts (tested in the bridge's conformance tests).
    let optional: [(&str, &str, Value); 15] = [
        ("", "reports_dir", Value::String("reports".into())),
        ("env", "factory", Value::String("pato_sim.registry:blocks".into())),
        ("dataset", "expert_noise", Value::Float(0.1)),
        ("gate", "gamma", Value::Float(1e-3)),
        ("gate", "omega", Value::Float(1e-3)),
        ("fleet", "episode_seconds", Value::Float(60.0)),
        ("fleet", "stop_after_demonstrations", Value::Integer(3)),
        ("fleet", "output_dir", Value::String("collected".into())),
        ("fleet", "practice_minutes", Value::Float(1.0)),
        ("studies", "results_dir", Value::String("results".into())),
        ("studies", "parallel", Value::Integer(2)),
        ("studies", "skill_spread", Value::Float(0.25)),
        ("continual", "output_dir", Value::String("continual".into())),
        ("gate", "hysteresis", Value::Float(0.5)),
        ("continual", "warm_learning_rate", Value::Float(1e-4)),
    ];
    for (section, key, value) in optional {
        // An optional section (`[continual]`) only where the config has it.
        let table = if section.is_empty() { v.as_table_mut() } else { v.get_mut(section).and_then(Value::as_table_mut) };
        if let Some(table) = table {
            table.entry(key).or_insert(value);
        }
    }
    v
}

/// Integer keys where 0 is a valid value, and why.
const ZERO_ALLOWED: &[&str] = &[
    "dataset.seed",    // any seed
    "train.seed",      // any seed
    "gate.seed",       // any seed
    "fleet.seed",      // any seed
    "gate.rollout_episodes",    // the policy's own rollouts are an optional extra source of calibration values
    "fleet.q_rollouts",         // Q then learns from D_pre alone
    "operator.handback_steps",  // hand back right at the end of the decision point
    "thriftydagger.min_states", // the thresholds follow the session's states from the first one
    "studies.user_study.practice_tasks", // no practice
    "continual.practice_tasks",          // no practice
];

/// Float keys whose range ends at 1 (fractions, probabilities, rates).
const AT_MOST_ONE: &[&str] = &[
    "fleet.perturbed_fraction",
    "gate.target_rate",
    "gate.rule.catch_rate",
    "gate.hysteresis",
    "model.q.discount",
    "model.q.polyak",
    "model.q.positive_fraction",
    "thriftydagger.target_rate",
    "thriftydagger.initial_risk",
    "thriftydagger.initial_handback_risk",
    "train.validation_fraction",
    "operator.teleop_speed",
    "operator.preempt_probability",
    "studies.operator_calibration.speeds",
];

/// String keys that take any text; the task names are checked against the environment's.
const FREE_TEXT: &[&str] = &["name", "env.name", "dataset.path", "train.run_dir", "reports_dir", "fleet.output_dir", "studies.results_dir", "continual.output_dir"];
const TASK_LISTS: &[&str] = &["dataset.tasks", "fleet.intended_tasks", "fleet.practice_tasks"];
/// Subtask names, checked against the environment's labels.
const SUBTASK_LISTS: &[&str] = &["operator.redirect_subtasks"];

/// The key an error about `path` must name: arrays of values are named as a whole (or by element).
fn named_key(path: &[Seg]) -> String {
    match path.last() {
        Some(Seg::Index(_)) if !matches!(path.get(path.len().wrapping_sub(2)), Some(Seg::Key(k)) if k == "sessions") => dotted(&path[..path.len() - 1]),
        _ => dotted(path),
    }
}

struct Walk {
    file: &'static str,
    base: Value,
    checked: usize,
    failures: Vec<String>,
}

impl Walk {
    fn parse(&self, v: &Value) -> Result<ExperimentConfig, String> {
        let text = toml::to_string(v).unwrap();
        ExperimentConfig::parse(&text, Path::new("/x/experiments/walk.toml")).map_err(|e| e.to_string())
    }

    /// `path` set to `value` must be refused with an error naming `key`.
    fn refused(&mut self, path: &[Seg], value: Value, key: &str, why: &str) {
        let mut v = self.base.clone();
        *get_mut(&mut v, path) = value.clone();
        self.checked += 1;
        match self.parse(&v) {
            Ok(_) => self.failures.push(format!("{}: `{}` = {value} ({why}) was accepted", self.file, dotted(path))),
            Err(e) if !(e.contains(&format!("`{key}`")) || e.contains(&format!("`{key}["))) || !e.contains("walk.toml") => {
                self.failures.push(format!("{}: `{}` = {value} ({why}): the error does not name `{key}`: {e}", self.file, dotted(path)))
            }
            Err(_) => {}
        }
    }
}

fn check_every_key(file: &'static str) -> (usize, Vec<String>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments").join(file);
    let base = full(&path);
    let mut w = Walk { file, base, checked: 0, failures: vec![] };
    w.parse(&w.base).unwrap_or_else(|e| panic!("{file} with its defaults written out: {e}"));
    let mut all = vec![];
    walk(&w.base, &mut vec![], &mut all);
    let (known_tasks, known_subtasks): (Vec<String>, Vec<String>) = {
        let c = w.parse(&w.base).unwrap();
        (c.dataset.tasks.iter().chain(&c.fleet.intended_tasks).cloned().collect(), c.operator.redirect_subtasks.clone())
    };
    for (path, value) in &all {
        let key = named_key(path);
        let plain = dotted(path);
        // The wrong type.
        let wrong = match value {
            Value::String(_) => Value::Integer(7),
            Value::Boolean(_) => Value::String("yes".into()),
            Value::Array(_) => Value::Boolean(true),
            Value::Table(_) => Value::Integer(3),
            _ => Value::String("x".into()),
        };
        w.refused(path, wrong, &key, "wrong type");
        match value {
            Value::Integer(_) => {
                w.refused(path, Value::Integer(-1), &key, "negative");
                if !ZERO_ALLOWED.contains(&plain.as_str()) && !plain.ends_with(".count_matched") {
                    w.refused(path, Value::Integer(0), &key, "zero");
                }
                w.refused(path, Value::Float(1.5), &key, "a fraction where a count goes");
            }
            Value::Float(_) => {
                for (bad, why) in [(f64::NAN, "NaN"), (f64::INFINITY, "infinite"), (-1.0, "negative")] {
                    w.refused(path, Value::Float(bad), &key, why);
                }
                if AT_MOST_ONE.contains(&key.as_str()) {
                    w.refused(path, Value::Float(1.5), &key, "above 1");
                }
            }
            Value::String(_) if TASK_LISTS.contains(&key.as_str()) => {
                // Accepted by the file, refused against the environment's tasks.
                let mut v = w.base.clone();
                *get_mut(&mut v, path) = Value::String("no_such_task".into());
                w.checked += 1;
                match w.parse(&v).map(|c| c.check_tasks(&known_tasks).map_err(|e| e.to_string())) {
                    Ok(Err(e)) if e.contains(&format!("`{key}`")) => {}
                    other => w.failures.push(format!("{file}: `{plain}` = \"no_such_task\": {other:?}")),
                }
            }
            Value::String(_) if SUBTASK_LISTS.contains(&key.as_str()) => {
                let mut v = w.base.clone();
                *get_mut(&mut v, path) = Value::String("no_such_subtask".into());
                w.checked += 1;
                match w.parse(&v).map(|c| c.check_subtasks(&known_subtasks).map_err(|e| e.to_string())) {
                    Ok(Err(e)) if e.contains(&format!("`{key}`")) => {}
                    other => w.failures.push(format!("{file}: `{plain}` = \"no_such_subtask\": {other:?}")),
                }
            }
            Value::String(_) if !FREE_TEXT.contains(&key.as_str()) => w.refused(path, Value::String("no_such_value".into()), &key, "not one of the names it takes"),
            Value::Table(_) => {
                // An unknown key in every section (and in every inline table).
                let mut v = w.base.clone();
                get_mut(&mut v, path).as_table_mut().unwrap().insert("no_such_key".into(), Value::Integer(1));
                w.checked += 1;
                let unknown = format!("{plain}.no_such_key");
                match w.parse(&v) {
                    Err(e) if e.contains(&format!("`{unknown}`")) || (plain == "gate.rule" && e.contains("`gate.rule`")) => {}
                    other => w.failures.push(format!("{file}: unknown key `{unknown}`: {:?}", other.map(|_| "accepted"))),
                }
            }
            _ => {}
        }
    }
    // An unknown key at the top.
    let mut v = w.base.clone();
    v.as_table_mut().unwrap().insert("no_such_key".into(), Value::Integer(1));
    w.checked += 1;
    if !matches!(w.parse(&v), Err(e) if e.contains("`no_such_key`")) {
        w.failures.push(format!("{file}: an unknown top-level key is not refused by name"));
    }
    (w.checked, w.failures)
}

#[test]
fn every_key_of_both_experiment_configs_refuses_a_bad_value_and_an_unknown_key_by_name() {
    let mut failures = vec![];
    for file in ["blocks.toml", "kitchen.toml"] {
        let (checked, f) = check_every_key(file);
        assert!(checked > 300, "{file}: only {checked} checks");
        failures.extend(f);
    }
    assert!(failures.is_empty(), "{} keys not checked:\n{}", failures.len(), failures.join("\n"));
}
