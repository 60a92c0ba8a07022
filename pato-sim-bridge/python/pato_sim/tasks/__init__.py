"""Tasks: dm_control composer tasks (`base.LabelledTask`) that compose entities into a model and
define reset, action, observation (entity observables) and per-step labels."""
