"""The swap task on a simulated robosuite arm: scene, motion, primitives, observer, and the `Env` over them."""
