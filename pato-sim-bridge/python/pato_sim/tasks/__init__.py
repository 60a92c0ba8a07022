"""Tasks: compose entities into a model and define reset, observation and per-step labels."""
