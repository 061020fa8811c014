"""Simulators used to generate data and to evaluate policies in closed loop (MuJoCo, headless).

Modules import their simulator lazily; ``e2data.sim.metaworld.MetaworldSim`` is the Meta-world wrapper
shared by the converter (``e2data convert metaworld``) and the evaluator (``e2data eval metaworld``), so
both see exactly the same cameras, intrinsics, poses and end-effector definition.
"""

# Largest --size a renderer is asked for: MuJoCo's offscreen framebuffer fails past the GL renderbuffer limit
# (8192-16384 px on common drivers, less on some), per episode; refusing up front gives one line instead.
MAX_RENDER_SIZE = 4096
