//! The same numbers on every machine: a short training of the three D_pre model families on the
//! LeRobot fixture (no simulator) gives losses equal bit for bit to the ones stored in
//! `tests/fixtures/same_numbers.json`, whatever the CPU offers beyond AVX2 and FMA, the number
//! of threads or the product kernel. Losses are compared as the loss files print them, which
//! is f32's shortest exact form, so equal text is equal bits.
//!
//! A CPU without AVX-512 is checked here too, with `qemu-x86_64` (installed by the test where it
//! can be, Debian's `qemu-user`): QEMU emulates an AVX2 machine (`-cpu Haswell`), so the dispatch in PATO's
//! products, in burn, in glibc takes that machine's paths.
//!
//! After a change that is meant to change the numbers (a model, the training loop), write the
//! stored values again with `PATO_WRITE_NUMERICS=1 cargo test -p pato-train --test
//! same_numbers`, which also records the CPU they were made on.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::text;

const MODELS: [&str; 3] = ["subgoal_cvae", "skill_ensemble", "flat_ensemble"];

fn stored_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/same_numbers.json")
}

/// The experiment: the fixture's 8 episodes, budgets long enough for a rounding to show, and a
/// narrower skill ensemble (widths off the kernels' 8, 16 and 32 columns, so their masked
/// edges run; and fast enough under emulation).
fn experiment(dir: &Path) -> PathBuf {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap().map(Result::unwrap) {
            if entry.file_type().unwrap().is_dir() { copy(&entry.path(), &to.join(entry.file_name())) } else { std::fs::copy(entry.path(), to.join(entry.file_name())).map(|_| ()).unwrap() }
        }
    }
    copy(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../pato-core/tests/fixtures/lerobot_lab/dataset"), &dir.join("data"));
    let config = dir.join("numbers.toml");
    std::fs::write(
        &config,
        "name = \"numbers\"\nreports_dir = \"reports\"\n[dataset]\npath = \"data\"\nsource = \"lerobot\"\n\
        [dataset.features]\nstate = [\"observation.state\", \"observation.environment_state\"]\naction = \"action\"\ngripper = \"gripper\"\neef_pos = \"observation.state\"\neef_pos_start = 0\n\
        [model.subgoal]\nsteps = 60\n[model.skill]\nmlp_width = 72\nlstm_hidden = 40\nsteps = 24\n[model.flat]\nsteps = 40\n\
        [train]\nrun_dir = \"run\"\neval_every = 4\nvalidation_fraction = 0.25\n",
    )
    .unwrap();
    config
}

/// Trains the experiment in a fresh folder with `env` set (and under `wrapper`, an emulator);
/// each model's loss file.
fn losses(env: &[(&str, &str)], wrapper: &[&str]) -> BTreeMap<String, String> {
    let dir = tempfile::tempdir().unwrap();
    let config = experiment(dir.path());
    let binary = env!("CARGO_BIN_EXE_pato-train");
    let mut command = match wrapper.split_first() {
        Some((program, args)) => {
            let mut c = Command::new(program);
            c.args(args).arg(binary);
            c
        }
        None => Command::new(binary),
    };
    let out = command.args(["train", config.to_str().unwrap()]).envs(env.iter().copied()).output().unwrap();
    assert!(out.status.success(), "{env:?} {wrapper:?}: {}", text(&out));
    MODELS.iter().map(|m| (m.to_string(), std::fs::read_to_string(dir.path().join(format!("run/losses/{m}.csv"))).unwrap())).collect()
}

/// This machine's CPU, as /proc/cpuinfo names it, and the vector features that matter here.
fn cpu() -> serde_json::Value {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |name: &str| info.lines().find(|l| l.starts_with(name)).and_then(|l| l.split_once(':')).map(|(_, v)| v.trim().to_string()).unwrap_or_default();
    let flags = field("flags");
    let features: Vec<&str> = ["avx2", "fma", "avx512f"].into_iter().filter(|f| flags.split_whitespace().any(|x| x == *f)).collect();
    serde_json::json!({ "model": field("model name"), "family": field("cpu family"), "model_number": field("model"), "features": features.join(" ") })
}

fn stored() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(stored_path()).expect("the stored losses")).unwrap()
}

fn assert_stored(got: &BTreeMap<String, String>, how: &str) {
    let stored = stored();
    for model in MODELS {
        let want = stored["losses"][model].as_str().unwrap();
        assert_eq!(got[model], want, "{model} {how}: the losses differ from the ones made on {} ({})", stored["made_on"]["model"], stored["made_on"]["features"]);
    }
}

#[test]
fn a_short_training_gives_the_stored_losses_bit_for_bit() {
    let got = losses(&[], &[]);
    if std::env::var_os("PATO_WRITE_NUMERICS").is_some() {
        let value = serde_json::json!({
            "made_on": cpu(),
            "how": "PATO_WRITE_NUMERICS=1 cargo test -p pato-train --test same_numbers",
            "losses": got,
        });
        std::fs::write(stored_path(), serde_json::to_string_pretty(&value).unwrap() + "\n").unwrap();
        return;
    }
    assert_stored(&got, "on this machine");
    println!("the stored losses (made on {}), and this machine: {}", stored()["made_on"], cpu());
}

#[test]
fn the_losses_are_the_same_for_every_kernel_and_thread_count() {
    let reference = losses(&[], &[]);
    let mut variants: Vec<Vec<(&str, &str)>> = vec![vec![("RAYON_NUM_THREADS", "1")], vec![("RAYON_NUM_THREADS", "3"), ("PATO_MATMUL_KERNEL", "portable")]];
    if pato_core::model::MatmulKernel::Avx2Fma.available() {
        variants.push(vec![("RAYON_NUM_THREADS", "2"), ("PATO_MATMUL_KERNEL", "avx2")]);
    }
    for env in variants {
        assert_eq!(losses(&env, &[]), reference, "{env:?}");
    }
}

#[test]
fn a_cpu_without_avx512_gives_the_stored_losses_too() {
    if let Err(why) = common::ensure_debian_packages(&[("qemu-x86_64", "qemu-user")]) {
        assert!(std::env::var_os("PATO_REQUIRE_QEMU").is_none(), "PATO_REQUIRE_QEMU is set but qemu-x86_64 is not installed: {why}");
        eprintln!("skipped: qemu-x86_64 is not installed: {why}");
        return;
    }
    // Haswell: AVX2 and FMA, no AVX-512. QEMU warns of CPUID bits it cannot emulate; harmless.
    let got = losses(&[], &["qemu-x86_64", "-cpu", "Haswell"]);
    assert_stored(&got, "on an emulated Haswell (AVX2 + FMA, no AVX-512)");
}
