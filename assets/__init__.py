"""Static MJCF assets of magic_mj (installed as the package `magic_mj.assets`)."""
