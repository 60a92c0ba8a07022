"""Environments from other libraries behind the worker's environment interface (see
`pato_sim.registry`), each loaded as `[env] factory = "pato_sim.adapters.<name>:make"`."""
