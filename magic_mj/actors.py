"""Old home of the actors; they live in `magic_mj.acting` (the acting layer) now."""

from magic_mj.acting import Actor, policy_actor, random_actor, scripted_actor

__all__ = ["Actor", "policy_actor", "random_actor", "scripted_actor"]
