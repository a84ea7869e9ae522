"""maskrcnn: not written yet."""


def add_arguments(p):
    pass


def run(args):
    raise SystemExit("reference_taps.py maskrcnn: not written yet")
