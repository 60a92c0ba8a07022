"""What a task says about one state, beside the observation (see PROTOCOL.md, `transition`)."""

import dataclasses


@dataclasses.dataclass(frozen=True)
class Labels:
    subtask: str
    decision_point: bool
    achieved: str | None
    failed: bool
    # Tasks the state is still consistent with: all of them before the robot commits to a
    # branch. The simulated operator uses it to notice a robot pursuing the wrong subtask.
    consistent: tuple[str, ...]
    # Whether the state belongs to a transition D_pre never shows; None means "the episode was
    # reset with perturb", for tasks whose novelty is a perturbed scene.
    unseen: bool | None = None
    # What the state asks of D_pre, for the operator's learning and the reports: in the
    # kitchen `{layout}/{food}[@{where the meat lies}]/{phase}`; "" where a task has none.
    situation: str = ""
