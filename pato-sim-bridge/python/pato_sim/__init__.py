"""pato_sim: MuJoCo simulation environments for PATO, served to the Rust side over JSON Lines.

See ../PROTOCOL.md for the wire protocol, `pato_sim.registry` for the environments and
`pato_sim.worker` for the process the Rust bridge talks to.
"""

import os

# dm_control picks an OpenGL backend at import time and, without a display, prints GLFW
# warnings. We never render on the hot path, so default to no renderer (callers that do want
# pixels can still set MUJOCO_GL themselves before importing pato_sim).
os.environ.setdefault("MUJOCO_GL", "disable")

PROTOCOL_VERSION = 1
