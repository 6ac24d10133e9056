"""The task on a simulated robosuite arm: scene, motion, primitives, observer, and the `Env` over them."""

# The robots that carry out the task (README, "The robots"); robosuite builds others, which do not (docs/arm.md).
# Here, where importing it loads nothing (not robosuite), for the start-up checks.
SUPPORTED_ROBOTS = ("Panda", "Baxter", "UR5e", "Kinova3", "Sawyer")
