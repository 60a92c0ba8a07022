//! PATO's networks (burn, CPU): the subgoal CVAE, the skill-policy ensemble, the flat-policy
//! ensemble and ThriftyDAgger's twin Q-function, all built from member-batched MLPs; and frozen,
//! inference-only copies of the CVAE decoder and the skill ensemble for the gate's hot path.

pub mod backend_rng;
mod ensemble_mlp;
mod flat_policy;
mod frozen;
mod fused_layer;
mod fused_lstm;
mod host_ops;
mod small_matmul;
mod vector_math;
mod q_function;
mod skill_policy;
mod subgoal_cvae;

pub use ensemble_mlp::{EnsembleBatchNorm, EnsembleLinear, EnsembleLinearConfig, EnsembleMlp, EnsembleMlpConfig, LEAKY_SLOPE};
pub use fused_lstm::{unroll as lstm_unroll, unroll_composed as lstm_unroll_composed};
pub use small_matmul::{Kernel as MatmulKernel, current_kernel as matmul_kernel, matmul_with};
pub use frozen::{FrozenDecoder, FrozenLinear, FrozenMlp, FrozenPlans, FrozenSkill, FrozenSkills};
pub use flat_policy::{FlatEnsemble, FlatEnsembleConfig, GaussianActions};
pub use q_function::{TwinQ, TwinQConfig};
pub use skill_policy::{GRIPPER_CLASSES, SkillEnsemble, SkillEnsembleConfig, SkillPlan};
pub use subgoal_cvae::{CvaeLoss, SubgoalCvae, SubgoalCvaeConfig};
