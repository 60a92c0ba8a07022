//! Checkpoints and loss curves in the run folder: saving, loading, comparing weights.

use super::*;

pub(crate) fn write_curve(run: &RunFolder, name: &str, curve: &LossCurve) -> Result<(), Error> {
    crate::files::write_bytes(&run.loss_csv(name), curve.to_csv().as_bytes())?;
    let positive = curve.rows.iter().all(|r| r.1 > 0.0 && r.2.is_none_or(|v| v > 0.0));
    let mut chart = LineChart::new(format!("{name}: training loss"), "training step", "loss")
        .series("train (mean since last point)", curve.rows.iter().map(|r| (r.0 as f64, r.1 as f64)).collect());
    if curve.rows.iter().any(|r| r.2.is_some()) {
        chart = chart.series("validation", curve.rows.iter().filter_map(|r| r.2.map(|v| (r.0 as f64, v as f64))).collect());
    }
    chart.log_y = positive;
    chart.draw(&run.loss_png(name))?;
    Ok(())
}

pub(crate) fn save<M: Module>(model: &M, run: &RunFolder, name: &str) -> Result<(), Error> {
    let path = run.model_path(name);
    // valid() first: it syncs batch-norm running statistics into what is recorded.
    let bytes = model.valid().into_record().into_bytes().map_err(|e| RunError::Record { path: path.clone(), message: e.to_string() })?;
    // Atomically: a kill mid-write must not leave half a checkpoint under the manifest's name.
    crate::files::write_bytes(&path, &bytes)?;
    Ok(())
}

/// Loads a checkpoint into the module `fresh` initialises (on the generator alone: see
/// `model::backend_rng`).
pub fn load<M: Module>(fresh: impl FnOnce() -> M, run: &RunFolder, name: &str) -> Result<M, RunError> {
    let path = run.model_path(name);
    crate::model::backend_rng::exclusive(|| fresh().try_load_file(&path)).map_err(|e| RunError::Record { path, message: e.to_string() })
}

/// Every float parameter of a module, flattened, by its module path: what a checkpoint holds
/// beside burn's parameter ids, which are random per process (so two checkpoints of the same
/// weights differ as files). For comparing trained weights.
pub fn parameters<M: Module>(model: &M) -> BTreeMap<String, Vec<f32>> {
    use burn::module::{ModuleVisitor, Param};
    struct Collect {
        path: Vec<String>,
        out: BTreeMap<String, Vec<f32>>,
    }
    impl ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let values = param.val().into_data().try_to_vec::<f32>().expect("float parameters are f32");
            self.out.insert(self.path.join("."), values);
        }
    }
    let mut visitor = Collect { path: vec![], out: BTreeMap::new() };
    model.visit(&mut visitor);
    visitor.out
}

/// The weights of every checkpoint in the config's run folder that exists (every [`ModelKind`]), by model name, then parameter path.
pub fn checkpoint_parameters(config: &ExperimentConfig, device: &Device) -> Result<BTreeMap<String, BTreeMap<String, Vec<f32>>>, Error> {
    let spec = Dataset::open_for(config)?.spec().clone();
    let run = RunFolder::new(config.run_dir());
    let mut out = BTreeMap::new();
    for kind in ModelKind::TRAINED_ON_D_PRE.into_iter().chain([ModelKind::QFunction]) {
        let name = kind.name();
        if !run.model_path(name).exists() {
            continue;
        }
        let weights = match kind {
            ModelKind::SubgoalCvae => parameters(&load(|| cvae_config(config, &spec).init(device), &run, name)?),
            ModelKind::SkillEnsemble => parameters(&load(|| skill_config(config, &spec).init(device), &run, name)?),
            ModelKind::FlatEnsemble => parameters(&load(|| flat_config(config, &spec).init(device), &run, name)?),
            ModelKind::QFunction => parameters(&load(|| q_config(config, &spec).init(device), &run, name)?),
        };
        out.insert(name.to_string(), weights);
    }
    Ok(out)
}
