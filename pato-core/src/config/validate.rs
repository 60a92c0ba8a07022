//! Checks a parsed config: every value in its range, and keys that only make sense together.

use super::{ConfigError, DatasetSource, ExperimentConfig, Method, OperatorConfig, ThresholdRule, WrongBranchCorrection};
use super::dataset::{NO_GRIPPER, default_max_attempts, one};

impl ExperimentConfig {
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        if self.name.trim().is_empty() || self.name.contains(['/', '\\']) {
            return Err(self.invalid("name", "must be a non-empty name without slashes"));
        }
        match self.dataset.source {
            DatasetSource::Generated => self.validate_generated()?,
            DatasetSource::Lerobot => self.validate_lab_dataset()?,
            DatasetSource::Session => self.validate_session_dataset()?,
        }
        if let Some(noise) = self.dataset.expert_noise
            && !(noise.is_finite() && noise >= 0.0)
        {
            return Err(self.invalid("dataset.expert_noise", format!("must be a finite number >= 0, got {noise}")));
        }
        if !(self.dataset.expert_speed.is_finite() && self.dataset.expert_speed > 0.0) {
            return Err(self.invalid("dataset.expert_speed", format!("must be a finite number > 0, got {}", self.dataset.expert_speed)));
        }
        if self.dataset.max_attempts == 0 {
            return Err(self.invalid("dataset.max_attempts", "must be at least 1"));
        }
        let cameras = &self.dataset.cameras;
        for (key, side) in [("dataset.cameras.width", cameras.width), ("dataset.cameras.height", cameras.height)] {
            // The video's colour planes are half size, and the simulator renders 16 to 1024.
            if !(16..=1024).contains(&side) || side % 2 != 0 {
                return Err(self.invalid(key, format!("must be an even number of pixels from 16 to 1024, got {side}")));
            }
        }
        if (cameras.d_pre || cameras.console) && cameras.names.is_empty() {
            return Err(self.invalid("dataset.cameras.names", "must name at least one camera (or set d_pre and console to false)"));
        }
        if let Some((_, twice)) = cameras.names.iter().enumerate().find(|(i, c)| cameras.names[..*i].contains(c)) {
            return Err(self.invalid("dataset.cameras.names", format!("names `{twice}` twice")));
        }
        let m = &self.model;
        if !(m.action_std_floor.is_finite() && m.action_std_floor > 0.0) {
            return Err(self.invalid("model.action_std_floor", format!("must be a finite number > 0, got {}", m.action_std_floor)));
        }
        for (key, value) in [
            ("model.goal_horizon", m.goal_horizon),
            ("model.skill_horizon", m.skill_horizon),
            ("model.action_repeat", m.action_repeat),
            ("model.ensemble_size", m.ensemble_size),
            ("model.subgoal.latent", m.subgoal.latent),
            ("model.subgoal.width", m.subgoal.width),
            ("model.subgoal.depth", m.subgoal.depth),
            ("model.skill.mlp_width", m.skill.mlp_width),
            ("model.skill.mlp_depth", m.skill.mlp_depth),
            ("model.skill.lstm_hidden", m.skill.lstm_hidden),
            ("model.flat.width", m.flat.width),
            ("model.flat.depth", m.flat.depth),
            ("model.q.width", m.q.width),
            ("model.q.depth", m.q.depth),
            ("train.batch_size", self.train.batch_size),
            ("train.seeds", self.train.seeds),
            ("train.eval_every", self.train.eval_every),
        ] {
            if value == 0 {
                return Err(self.invalid(key, "must be at least 1"));
            }
        }
        for (key, steps) in [("model.subgoal.steps", m.subgoal.steps), ("model.skill.steps", m.skill.steps), ("model.flat.steps", m.flat.steps), ("model.q.steps", m.q.steps)] {
            if steps == 0 {
                return Err(self.invalid(key, "must be at least 1 (a model trained for 0 steps is its random initialisation)"));
            }
        }
        if self.model.ensemble_size < 2 {
            return Err(self.invalid("model.ensemble_size", "must be at least 2 (disagreement needs two members)"));
        }
        if !(self.model.subgoal.beta >= 0.0 && self.model.subgoal.beta.is_finite()) {
            return Err(self.invalid("model.subgoal.beta", "must be a finite number >= 0"));
        }
        if !(self.train.learning_rate > 0.0 && self.train.learning_rate.is_finite()) {
            return Err(self.invalid("train.learning_rate", "must be a positive number"));
        }
        if !(0.0..0.9).contains(&self.train.validation_fraction) {
            return Err(self.invalid("train.validation_fraction", "must be in [0, 0.9)"));
        }
        if self.gate.disagreement_steps == 0 || self.gate.disagreement_steps > self.model.skill_horizon {
            return Err(self.invalid("gate.disagreement_steps", format!("must lie in 1..={} (the skill horizon)", self.model.skill_horizon)));
        }
        // Calibration's should-ask values: omega's from the held-out decision points, gamma's
        // from the perturbed (unseen) scenes; without them a threshold has nothing to separate.
        for (key, n) in [("gate.held_out_episodes", self.gate.held_out_episodes), ("gate.perturbed_episodes", self.gate.perturbed_episodes)] {
            if n == 0 {
                return Err(self.invalid(key, "must be at least 1 (calibration takes its should-ask values from these episodes)"));
            }
        }
        if self.gate.subgoal_samples < 2 {
            return Err(self.invalid("gate.subgoal_samples", "must be at least 2 (a variance needs two samples)"));
        }
        if self.gate.rule == ThresholdRule::ByHand {
            return Err(self.invalid("gate.rule", "\"by_hand\" is what the console's tune page records in thresholds.toml; to fix thresholds in the config, set gate.gamma and gate.omega"));
        }
        if let ThresholdRule::CatchRate(rate) = self.gate.rule
            && !(rate > 0.0 && rate <= 1.0)
        {
            return Err(self.invalid("gate.rule.catch_rate", "must lie in (0, 1]"));
        }
        if !(self.gate.target_rate > 0.0 && self.gate.target_rate < 1.0) {
            return Err(self.invalid("gate.target_rate", "must lie strictly between 0 and 1"));
        }
        if let Some(h) = self.gate.hysteresis
            && !(h > 0.0 && h < 1.0)
        {
            return Err(self.invalid("gate.hysteresis", format!("must lie strictly between 0 and 1 (the share of each threshold below which control returns to the robot), got {h}")));
        }
        for (key, v) in [("gate.gamma", self.gate.gamma), ("gate.omega", self.gate.omega)] {
            if let Some(v) = v
                && !(v.is_finite() && v >= 0.0)
            {
                return Err(self.invalid(key, format!("must be a finite number >= 0, got {v}")));
            }
        }
        if let Some(c) = &self.continual {
            if c.rounds == 0 {
                return Err(self.invalid("continual.rounds", "must be at least 1"));
            }
            if !(c.minutes.is_finite() && c.minutes > 0.0) {
                return Err(self.invalid("continual.minutes", format!("must be a positive number of minutes, got {}", c.minutes)));
            }
            if let Some(n) = c.tasks_per_operator
                && (n == 0 || n > self.intended_tasks().len())
            {
                return Err(self.invalid("continual.tasks_per_operator", format!("must be from 1 to the {} tasks of fleet.intended_tasks, got {n}", self.intended_tasks().len())));
            }
            if c.practice_tasks > 0 && c.tasks_per_operator.is_none() {
                return Err(self.invalid("continual.practice_tasks", "are drawn with each operator's tasks, so they need continual.tasks_per_operator (rounds of minutes practise by fleet.practice_minutes)"));
            }
            if let Some(lr) = c.warm_learning_rate
                && !(lr.is_finite() && lr > 0.0)
            {
                return Err(self.invalid("continual.warm_learning_rate", format!("must be a positive number, got {lr}")));
            }
            if c.operators == 0 {
                return Err(self.invalid("continual.operators", "must be at least 1"));
            }
            if !c.d_pre && !c.retrain {
                return Err(self.invalid("continual.retrain", "must be true when continual.d_pre = false: without D_pre and without retraining there is never an assistant"));
            }
            if c.warm_steps == 0 {
                return Err(self.invalid("continual.warm_steps", "must be at least 1 (start = \"scratch\" retrains with each model's own steps instead)"));
            }
        }
        let f = &self.fleet;
        if f.robots == 0 {
            return Err(self.invalid("fleet.robots", "must be at least 1"));
        }
        if f.max_episode_steps == 0 {
            return Err(self.invalid("fleet.max_episode_steps", "must be at least 1"));
        }
        // The command line refuses `--minutes 0` as well: a session of no time collects nothing.
        if !(f.minutes.is_finite() && f.minutes > 0.0) {
            return Err(self.invalid("fleet.minutes", format!("must be a positive number of minutes, got {}", f.minutes)));
        }
        if !(f.reset_seconds.is_finite() && f.reset_seconds >= 0.0) {
            return Err(self.invalid("fleet.reset_seconds", format!("must be a finite number >= 0, got {}", f.reset_seconds)));
        }
        if !(0.0..=1.0).contains(&f.perturbed_fraction) {
            return Err(self.invalid("fleet.perturbed_fraction", "must lie in [0, 1]"));
        }
        if let Some(v) = f.episode_seconds
            && !(v.is_finite() && v > 0.0)
        {
            return Err(self.invalid("fleet.episode_seconds", format!("must be a positive number of seconds, got {v}")));
        }
        if let Some(v) = f.practice_minutes
            && !(v.is_finite() && v > 0.0)
        {
            return Err(self.invalid("fleet.practice_minutes", format!("must be a positive number of minutes, got {v}")));
        }
        if !f.practice_tasks.is_empty() && f.practice_minutes.is_none() {
            return Err(self.invalid("fleet.practice_tasks", "are practised only with fleet.practice_minutes set"));
        }
        if f.stop_after_demonstrations == Some(0) {
            return Err(self.invalid("fleet.stop_after_demonstrations", "must be at least 1 (a session that stops at 0 collects nothing)"));
        }
        if let Some(env) = &self.env {
            if env.name.trim().is_empty() {
                return Err(self.invalid("env.name", "must name an environment"));
            }
            if let Some(f) = &env.factory {
                let parts = f.split_once(':');
                if !parts.is_some_and(|(module, callable)| !module.trim().is_empty() && !callable.trim().is_empty() && !callable.contains(':')) {
                    return Err(self.invalid("env.factory", format!("must be `package.module:callable`, got `{f}`")));
                }
            } else if env.options.is_some() {
                return Err(self.invalid("env.options", "are the keyword arguments of env.factory, which is not set"));
            }
        }
        let o = &self.operator;
        for (key, v) in [
            ("operator.reaction_seconds", o.reaction_seconds),
            ("operator.reaction_spread", o.reaction_spread),
            ("operator.switch_seconds", o.switch_seconds),
            ("operator.watch_seconds", o.watch_seconds),
            ("operator.detection_seconds", o.detection_seconds),
            ("operator.glance_seconds", o.glance_seconds),
            ("operator.side_task_seconds", o.side_task_seconds),
            ("operator.side_task_spread", o.side_task_spread),
            ("operator.view_switch_seconds", o.view_switch_seconds),
            ("operator.reset_seconds", o.reset_seconds),
            ("operator.stall_seconds", o.stall_seconds),
            ("operator.stall_distance", o.stall_distance),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(self.invalid(key, format!("must be a finite number >= 0, got {v}")));
            }
        }
        if !o.redirect_subtasks.is_empty() && o.wrong_branch_correction != WrongBranchCorrection::Reset {
            return Err(self.invalid("operator.redirect_subtasks", "applies only with wrong_branch_correction = \"reset\" (undo always drives)"));
        }
        if !(0.0..=1.0).contains(&o.preempt_probability) {
            return Err(self.invalid("operator.preempt_probability", format!("must lie in [0, 1], got {}", o.preempt_probability)));
        }
        if o.side_task_items_per_look == 0 {
            return Err(self.invalid("operator.side_task_items_per_look", "must be at least 1"));
        }
        if !(o.teleop_speed > 0.0 && o.teleop_speed <= 1.0) {
            return Err(self.invalid("operator.teleop_speed", "must lie in (0, 1]"));
        }
        if !(o.teleop_noise.is_finite() && o.teleop_noise >= 0.0) {
            return Err(self.invalid("operator.teleop_noise", "must be a finite number >= 0"));
        }
        self.validate_studies()?;
        if !(self.thriftydagger.target_rate > 0.0 && self.thriftydagger.target_rate < 1.0) {
            return Err(self.invalid("thriftydagger.target_rate", "must lie strictly between 0 and 1"));
        }
        // Risk is 1 - Q with Q a probability of success.
        for (key, v) in [("thriftydagger.initial_risk", self.thriftydagger.initial_risk), ("thriftydagger.initial_handback_risk", self.thriftydagger.initial_handback_risk)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(self.invalid(key, format!("must lie in [0, 1] (a risk is 1 - a probability of success), got {v}")));
            }
        }
        if self.thriftydagger.retrain_every_steps == 0 {
            return Err(self.invalid("thriftydagger.retrain_every_steps", "must be at least 1: ThriftyDAgger retrains its Q-function once per iteration of this many steps"));
        }
        if self.thriftydagger.q_update_steps == 0 {
            return Err(self.invalid("thriftydagger.q_update_steps", "must be at least 1: ThriftyDAgger retrains its Q-function during collection"));
        }
        let q = &self.model.q;
        if q.batch_size == 0 {
            return Err(self.invalid("model.q.batch_size", "must be at least 1"));
        }
        for (key, v) in [("model.q.positive_fraction", q.positive_fraction), ("model.q.discount", q.discount), ("model.q.polyak", q.polyak)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(self.invalid(key, format!("must lie in [0, 1], got {v}")));
            }
        }
        Ok(())
    }

    /// D_pre generated in the simulator: the generator's settings.
    fn validate_generated(&self) -> Result<(), ConfigError> {
        if self.env.is_none() {
            return Err(self.invalid("env", "must be set: D_pre is generated in its simulator (an experiment on a LeRobot dataset of your own sets dataset.source = \"lerobot\" instead)"));
        }
        if self.dataset.features.is_some() {
            return Err(self.invalid("dataset.features", "maps the features of a LeRobot dataset of your own, which needs dataset.source = \"lerobot\""));
        }
        if self.dataset.episodes == 0 {
            return Err(self.invalid("dataset.episodes", "must be at least 1"));
        }
        if self.dataset.tasks.is_empty() {
            return Err(self.invalid("dataset.tasks", "must list at least one task"));
        }
        Ok(())
    }

    /// A recorded session as D_pre: no generator settings (it brings its own episodes) and no
    /// feature mapping (PATO wrote it).
    fn validate_session_dataset(&self) -> Result<(), ConfigError> {
        let d = &self.dataset;
        if d.features.is_some() {
            return Err(self.invalid("dataset.features", "maps the features of a LeRobot dataset of your own (dataset.source = \"lerobot\"); a session PATO recorded needs none"));
        }
        self.refuse_generator_settings("a recorded session (dataset.source = \"session\")")
    }

    /// A D_pre that brings its own episodes and tasks (`what` it is) takes none of the generated
    /// D_pre's settings: they would be silently ignored. A default left as it is says nothing.
    fn refuse_generator_settings(&self, what: &str) -> Result<(), ConfigError> {
        let d = &self.dataset;
        for (key, set) in [
            ("dataset.episodes", d.episodes != 0),
            ("dataset.tasks", !d.tasks.is_empty()),
            ("dataset.expert_noise", d.expert_noise.is_some()),
            ("dataset.expert_speed", d.expert_speed != one()),
            ("dataset.seed", d.seed != 0),
            ("dataset.max_attempts", d.max_attempts != default_max_attempts()),
        ] {
            if set {
                return Err(self.invalid(key, format!("is a setting of the generated D_pre; {what} brings its own episodes and tasks: remove it")));
            }
        }
        Ok(())
    }

    /// A lab's LeRobot dataset: the feature mapping, and no generator settings or simulator
    /// stages (which the dataset cannot serve).
    fn validate_lab_dataset(&self) -> Result<(), ConfigError> {
        let d = &self.dataset;
        let Some(features) = &d.features else {
            return Err(self.invalid("dataset.features", "must be set with dataset.source = \"lerobot\": which features are the state (`state = [\"observation.state\"]`), the action (`action = \"action\"`), its gripper dimension (`gripper`, or \"none\") and the end-effector position (`eef_pos`)"));
        };
        self.refuse_generator_settings("a LeRobot dataset (dataset.source = \"lerobot\")")?;
        if self.env.is_some() {
            return Err(self.invalid(
                "env",
                "cannot be combined with dataset.source = \"lerobot\" yet: calibration, evaluation and collection in a simulator would need the dataset's features to match the environment's observation and action, which PATO does not check yet; remove [env] to train and calibrate on the dataset alone",
            ));
        }
        let s = &self.studies;
        if s.user_study.is_some() || s.fleet_scaling.is_some() || s.ablations.is_some() || s.bc.is_some() || s.sensitivity.is_some() || s.operator_calibration.is_some() || s.continual.is_some() {
            return Err(self.invalid("studies", "run sessions in a simulator, which an experiment on a LeRobot dataset alone has none of ([env] is not set)"));
        }
        if features.state.is_empty() {
            return Err(self.invalid("dataset.features.state", "must name at least one feature"));
        }
        let named = |name: &String| features.state.contains(name) || features.action == *name;
        if let Some((_, twice)) = features.state.iter().enumerate().find(|(i, f)| features.state[..*i].contains(f)) {
            return Err(self.invalid("dataset.features.state", format!("names `{twice}` twice")));
        }
        if features.state.contains(&features.action) {
            return Err(self.invalid("dataset.features.action", format!("`{}` is also a state feature", features.action)));
        }
        if !features.state.contains(&features.eef_pos) {
            return Err(self.invalid("dataset.features.eef_pos", format!("must be one of the state features ({}), got `{}`", features.state.join(", "), features.eef_pos)));
        }
        if features.gripper.is_none() {
            return Err(self.invalid(
                "dataset.features.gripper",
                format!("must be set: the name of the action's gripper dimension (its last; above 0 closes), or \"{NO_GRIPPER}\" where every action dimension is continuous"),
            ));
        }
        if let Some(subtask) = &features.subtask
            && named(subtask)
        {
            return Err(self.invalid("dataset.features.subtask", format!("`{subtask}` is a state or action feature; the subtask is a label of its own")));
        }
        Ok(())
    }

    fn validate_studies(&self) -> Result<(), ConfigError> {
        let s = &self.studies;
        if !(s.operator_spread.is_finite() && s.operator_spread >= 0.0) {
            return Err(self.invalid("studies.operator_spread", "must be a finite number >= 0"));
        }
        if s.parallel == Some(0) {
            return Err(self.invalid("studies.parallel", "must be at least 1"));
        }
        let positive = |key: &str, v: f64| if v.is_finite() && v > 0.0 { Ok(()) } else { Err(self.invalid(key, format!("must be a positive number, got {v}"))) };
        let some = |key: &str, n: usize| if n > 0 { Ok(()) } else { Err(self.invalid(key, "must be at least 1")) };
        let methods = |key: &str, m: &[Method]| {
            if m.is_empty() {
                return Err(self.invalid(key, "must list at least one method"));
            }
            match m.iter().enumerate().find(|(i, x)| m[..*i].contains(x)) {
                Some((_, twice)) => Err(self.invalid(key, format!("lists `{twice}` twice (each method is one cell)"))),
                None => Ok(()),
            }
        };
        // A value listed twice would plan the same cells twice under one job id.
        fn first_repeat<T: PartialEq + Copy>(values: &[T]) -> Option<T> {
            values.iter().enumerate().find(|(i, v)| values[..*i].contains(v)).map(|(_, v)| *v)
        }
        if let Some(u) = &s.user_study {
            some("studies.user_study.operators", u.operators)?;
            some("studies.user_study.tasks_per_operator", u.tasks_per_operator)?;
            methods("studies.user_study.methods", &u.methods)?;
            positive("studies.user_study.max_minutes", u.max_minutes)?;
            if self.fleet.intended_tasks.len() < u.tasks_per_operator {
                return Err(self.invalid("studies.user_study.tasks_per_operator", format!("is {}, but fleet.intended_tasks lists only {} tasks to draw from", u.tasks_per_operator, self.fleet.intended_tasks.len())));
            }
        }
        if let Some(m) = s.practice_minutes {
            positive("studies.practice_minutes", m)?;
        }
        if let Some(r) = &s.recorder_pace {
            if s.user_study.is_none() {
                return Err(self.invalid("studies.recorder_pace", "reruns the user study's assisted sessions: it needs [studies.user_study]"));
            }
            if r.paces.is_empty() {
                return Err(self.invalid("studies.recorder_pace.paces", "must list at least one pace"));
            }
            for &p in &r.paces {
                positive("studies.recorder_pace.paces", p)?;
                if p * f64::from(self.operator.teleop_speed) > 1.0 {
                    return Err(self.invalid("studies.recorder_pace.paces", format!("{p} x operator.teleop_speed is beyond the scripted expert's speed (1)")));
                }
            }
            if let Some(p) = first_repeat(&r.paces) {
                return Err(self.invalid("studies.recorder_pace.paces", format!("lists {p} twice")));
            }
        }
        if let Some(t) = &s.time_scale {
            if s.user_study.is_none() {
                return Err(self.invalid("studies.time_scale", "reruns the user study's assisted sessions: it needs [studies.user_study]"));
            }
            for (i, scale) in t.scales.iter().enumerate() {
                some(&format!("studies.time_scale.scales[{i}].goal_horizon"), scale.goal_horizon)?;
                some(&format!("studies.time_scale.scales[{i}].skill_horizon"), scale.skill_horizon)?;
            }
            if let Some(i) = (0..t.scales.len()).find(|&i| t.scales[..i].contains(&t.scales[i])) {
                return Err(self.invalid(&format!("studies.time_scale.scales[{i}]"), "lists a scale twice"));
            }
        }
        if let Some(f) = &s.fleet_scaling {
            some("studies.fleet_scaling.operators", f.operators)?;
            methods("studies.fleet_scaling.methods", &f.methods)?;
            positive("studies.fleet_scaling.minutes", f.minutes)?;
            if f.robots.is_empty() || f.robots.contains(&0) {
                return Err(self.invalid("studies.fleet_scaling.robots", "must list fleet sizes of at least 1"));
            }
            if let Some(n) = first_repeat(&f.robots) {
                return Err(self.invalid("studies.fleet_scaling.robots", format!("lists {n} twice")));
            }
        }
        if let Some(a) = &s.ablations {
            some("studies.ablations.operators", a.operators)?;
            some("studies.ablations.robots", a.robots)?;
            methods("studies.ablations.methods", &a.methods)?;
            positive("studies.ablations.minutes", a.minutes)?;
        }
        if let Some(b) = &s.bc {
            some("studies.bc.seeds", b.seeds)?;
            some("studies.bc.epochs", b.epochs)?;
            some("studies.bc.rollouts", b.rollouts)?;
            if b.operators == Some(0) {
                return Err(self.invalid("studies.bc.operators", "must be at least 1"));
            }
            if b.operators.is_none() && s.fleet_scaling.is_none() {
                return Err(self.invalid("studies.bc.operators", "must be set when there is no [studies.fleet_scaling] to take it from"));
            }
            if b.sessions.is_empty() {
                return Err(self.invalid("studies.bc.sessions", "must list at least one session"));
            }
            for (i, session) in b.sessions.iter().enumerate() {
                some(&format!("studies.bc.sessions[{i}].robots"), session.robots)?;
                positive(&format!("studies.bc.sessions[{i}].minutes"), session.minutes)?;
                if let Some(k) = session.count_matched {
                    let target = b.sessions.get(k).filter(|t| k != i && t.count_matched.is_none());
                    if target.is_none() {
                        return Err(self.invalid(&format!("studies.bc.sessions[{i}].count_matched"), format!("is {k}; it must name another session of the list (0-based) that is not count-matched itself")));
                    }
                }
            }
        }
        if !(s.skill_spread.is_finite() && s.skill_spread >= 0.0) {
            return Err(self.invalid("studies.skill_spread", "must be a finite number >= 0"));
        }
        if let Some(c) = &s.operator_calibration {
            some("studies.operator_calibration.operators", c.operators)?;
            if c.speeds.is_empty() {
                return Err(self.invalid("studies.operator_calibration.speeds", "must list at least one speed"));
            }
            for &v in &c.speeds {
                if !(v.is_finite() && v > 0.0 && v <= 1.0) {
                    return Err(self.invalid("studies.operator_calibration.speeds", format!("lists {v}; a speed is a fraction of the scripted expert's, in (0, 1]")));
                }
            }
            if let Some(v) = first_repeat(&c.speeds) {
                return Err(self.invalid("studies.operator_calibration.speeds", format!("lists {v} twice")));
            }
            if s.user_study.is_none() && s.fleet_scaling.is_none() {
                return Err(self.invalid("studies.operator_calibration", "runs sessions as the user study or the fleet-scaling study does, so one of them must be present"));
            }
        }
        if let Some(k) = &s.continual {
            let Some(c) = &self.continual else {
                return Err(self.invalid("studies.continual", "runs [continual]'s rounds for each arm, so [continual] must be present"));
            };
            if k.operators == 0 {
                return Err(self.invalid("studies.continual.operators", "must be at least 1"));
            }
            let all: Vec<_> = k.arms.iter().chain(&k.first_seed_arms).collect();
            if all.is_empty() {
                return Err(self.invalid("studies.continual.arms", "must list at least one arm (of: pato, hysteresis, auto_tune, frozen, unassisted, from_nothing)"));
            }
            if let Some((_, twice)) = all.iter().enumerate().find(|(i, a)| all[..*i].contains(a)) {
                return Err(self.invalid("studies.continual.arms", format!("names `{twice}` twice (in arms or first_seed_arms)")));
            }
            if !(k.hysteresis.is_finite() && k.hysteresis > 0.0 && k.hysteresis < 1.0) {
                return Err(self.invalid("studies.continual.hysteresis", format!("must lie strictly between 0 and 1 (the share of each threshold below which control returns to the robot), got {}", k.hysteresis)));
            }
            if let Some(n) = k.from_nothing_rounds
                && n < 2
            {
                return Err(self.invalid("studies.continual.from_nothing_rounds", format!("must be at least 2 (the first round has no assistant yet), got {n}")));
            }
            if !c.retrain || !c.d_pre {
                return Err(self.invalid("studies.continual", "chooses each arm's retraining and D_pre itself, so [continual] must keep retrain = true and d_pre = true (the frozen, unassisted and from_nothing arms set them)"));
            }
        }
        if let Some(v) = &s.sensitivity {
            if s.fleet_scaling.is_none() {
                return Err(self.invalid("studies.sensitivity", "reruns the fleet-scaling study, so [studies.fleet_scaling] must be present"));
            }
            if v.constants.is_empty() {
                return Err(self.invalid("studies.sensitivity.constants", format!("must name at least one constant to scale (of: {})", OperatorConfig::SCALABLE.join(", "))));
            }
            if v.factors.is_empty() {
                return Err(self.invalid("studies.sensitivity.factors", "must list at least one factor"));
            }
            if let Some(c) = v.constants.iter().enumerate().find(|(i, c)| v.constants[..*i].contains(c)).map(|(_, c)| c) {
                return Err(self.invalid("studies.sensitivity.constants", format!("names `{c}` twice")));
            }
            if let Some(f) = first_repeat(&v.factors) {
                return Err(self.invalid("studies.sensitivity.factors", format!("lists {f} twice")));
            }
            for c in &v.constants {
                if OperatorConfig::default().scaled(c, 1.0).is_none() {
                    return Err(self.invalid("studies.sensitivity.constants", format!("names `{c}`; it can scale: {}", OperatorConfig::SCALABLE.join(", "))));
                }
            }
            for &f in &v.factors {
                positive("studies.sensitivity.factors", f)?;
            }
            if v.operators == Some(0) {
                return Err(self.invalid("studies.sensitivity.operators", "must be at least 1"));
            }
        }
        Ok(())
    }
}
