"""Reference taps for `tog parity`: one module per network (see reference_taps.py)."""
