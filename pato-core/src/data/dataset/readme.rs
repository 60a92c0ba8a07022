//! `README.md` beside a dataset's files: what its columns mean, for whoever opens the folder or
//! trains a LeRobot policy on it, and which of a dataset checker's warnings are by design.

use super::*;

/// The README of a dataset described by `info` and `pato`.
pub(super) fn text(info: &DatasetInfo, pato: &PatoInfo) -> String {
    let spec = &pato.env;
    let (robot, scene) = state_split(info);
    let names = |key: &str| info.features.get(key).and_then(|f| f.names.clone()).unwrap_or_default().join(", ");
    let mut out = format!(
        "# A PATO dataset: {} of `{}`\n\n\
         LeRobot v3.0 layout, loadable by LeRobot as it is (`LeRobotDataset(repo_id, root=<this folder>)`).\n\
         PATO's own metadata (the environment spec, how it was recorded) is in `meta/pato.json`.\n\n\
         ## What a frame holds\n\n",
        match pato.kind {
            DatasetKind::Demonstrations => "demonstrations (D_pre)",
            DatasetKind::Session => "an assisted-collection session",
        },
        spec.name
    );
    out += &format!("- `observation.state` ({robot} values): the robot's own state: {}.\n", names("observation.state"));
    match scene {
        Some(n) => out += &format!("- `observation.environment_state` ({n} values): the scene's, the objects' poses: {}.\n", names(ENVIRONMENT_STATE)),
        None => out += "- No `observation.environment_state`: this dataset was written before PATO stored the scene apart, or its environment does not say where the robot's state ends. `pato-train migrate <this folder>` writes the split layout to a new folder.\n",
    }
    out += &format!("- `action` ({} values): {}{}.\n", spec.action_size, spec.action_names.join(", "), if spec.gripper { "; the last is the gripper command (above 0 closes it)" } else { "; every dimension continuous (no gripper)" });
    let cameras = camera_keys(info);
    if !cameras.is_empty() {
        out += &format!(
            "- Cameras, as LeRobot video features (AV1 in MP4, one file per episode under `videos/`): {}. Rendered from the simulator's state at each frame; their statistics are per colour channel.\n",
            cameras.iter().map(|c| format!("`{c}`")).collect::<Vec<_>>().join(", ")
        );
    }
    out += "- `subtask`: the environment's label of the state (a string); `decision_point`: the tasks branch here; `unseen`: a state D_pre never shows (or perturbed off it).\n";
    if pato.kind == DatasetKind::Session {
        out += "- `intervention`: the operator acted at this step (else the robot's policy did); `task_uncertainty`, `policy_uncertainty`: the gate's two signals (variances; -1 where no gate ran); `gate_reason`: why the gate handed the step to the operator (\"\" where it did not).\n";
    }
    out += "- The episode table's `pato/success` and `pato/seed` (-1: none) are PATO's too.\n\n\
             ## What a dataset checker warns about, by design\n\n\
             `lerobot-doctor check` passes the layout, the schema, the videos and training readiness, and warns about:\n\n\
             - `subtask` (and `gate_reason`) have no statistics: they are strings, and LeRobot computes statistics of numeric features only.\n\
             - Constant columns: in D_pre, `unseen` is false everywhere (the expert's demonstrations are D_pre's definition of seen), and `decision_point` is constant in an environment without branches; in a session no gate ran in (unassisted), `intervention` is true and the uncertainties are -1 everywhere. Leave them out of a policy's inputs; LeRobot's policies read `observation.*` and `action` only.\n\
             - The gripper command at its bound for much of an episode: it is a command to close or open (+1 or -1), held while an object is carried.\n\
             - Runs of identical actions in a console session (\"frozen\" actions), and action dimensions static for most of an episode: a person holding a key, or none, sends the same command step after step.\n\
             - Static, outlying or shifting dimensions of `observation.environment_state`: an object nobody moves stays where it is for a whole episode, an orientation flips sign (a quaternion and its negative are the same rotation), and episodes of different tasks and layouts put the objects in different places.\n\
             - No image features for a vision-language-action policy, in a dataset recorded without cameras (D_pre's default; `[dataset.cameras] d_pre = true` records them).\n\
             - Episodes shorter than a policy's action chunk: a short task is done in fewer steps; set the policy's chunk size below the episode length.\n";
    out
}
