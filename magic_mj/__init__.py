"""magic_mj: GRITSbot X robots in MJX playing MAGIC's soccer and predator-prey tasks.

    import magic_mj
    env = magic_mj.make("soccer-3v2")          # or pursuit-5, grid-pp-medium, ...
    state = env.reset(jax.random.key(0))
    state = env.step(state, action)             # action: [env.n_agents, *env.action_spec.shape]

Importing the package has no side effects; submodules load on first use.
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["make", "__version__"]


def make(name: str = "soccer-3v2", **overrides):
    """Build a task by name with config overrides; see `magic_mj.tasks.registry`."""
    from magic_mj.tasks.registry import make as _make

    return _make(name, **overrides)
