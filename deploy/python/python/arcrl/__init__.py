"""arcrl from Python: its environments behind gymnasium (one, or many stepped together in Rust
into numpy arrays), and its representations φ and ψ, offline from a source's files or live from a
run's representation server. ``docs/python.md`` in the repository is the guide.

    import gymnasium, arcrl
    env = gymnasium.make("arcrl/AntGoal-v0")
    envs = arcrl.vector_env("arcrl/Nav2dWall-v0", num_envs=256, seed=0)
    phi = arcrl.load_phi("deploy/pretrained/ant", "arc")
    env = arcrl.PhiObservation(gymnasium.make("arcrl/AntReachAvoid-v0"), phi)
"""

from ._arcrl import EnvCore, PhiClient, PhiNet, load_phi, load_psi, preset_names
from .envs import ENVIRONMENTS, ArcrlEnv, Registered, register_all
from .vector import ArcrlVectorEnv, vector_env
from .wrappers import PhiObservation, PhiShaping

__all__ = [
    "ENVIRONMENTS",
    "ArcrlEnv",
    "ArcrlVectorEnv",
    "EnvCore",
    "PhiClient",
    "PhiNet",
    "PhiObservation",
    "PhiShaping",
    "Registered",
    "load_phi",
    "load_psi",
    "preset_names",
    "vector_env",
]

register_all()
