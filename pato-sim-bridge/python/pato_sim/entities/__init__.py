"""dm_control composer entities (MJCF building blocks) composed by the tasks."""
