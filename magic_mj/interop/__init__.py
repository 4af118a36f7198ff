"""Adapters that let other frameworks drive magic_mj tasks (`dmenv`: DeepMind's `dm_env`, for
Acme and dm_control users). The PettingZoo and JaxMARL adapters are `magic_mj.pettingzoo` and
`magic_mj.jaxmarl`."""
