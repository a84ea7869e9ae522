"""clip: not written yet."""


def add_arguments(p):
    pass


def run(args):
    raise SystemExit("reference_taps.py clip: not written yet")
