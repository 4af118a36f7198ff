"""magic_mj: GRITSbot X robots in MJX playing MAGIC's soccer and predator-prey tasks."""
