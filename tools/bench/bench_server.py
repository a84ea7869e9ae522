"""Shared by the paired benches (tools/bench/*_vs_*.py): the Rust side (and
where it helps, the reference too) runs as a server answering one command per
stdin line with one JSON line, so each pair (ours, then the reference's) runs
back to back on the same machine state; the load average printed with every
result, and the CPU's model."""
import json
import os
import subprocess


def loadavg():
    return open("/proc/loadavg").read().split()[:3]


class Server:
    """A bench server started as `argv` with RAYON_NUM_THREADS=threads (and
    the variables in `env` set on top)."""

    def __init__(self, argv, threads, env=None):
        full = dict(os.environ, RAYON_NUM_THREADS=str(threads))
        full.update(env or {})
        self.p = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=full)

    def ask(self, cmd):
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()
        line = self.p.stdout.readline()
        if not line:
            raise SystemExit(f"bench server died on {cmd!r}")
        return json.loads(line)

    def close(self):
        self.p.stdin.write("quit\n")
        self.p.stdin.flush()
        self.p.wait()


def cpu_model():
    """The CPU's model name (from /proc/cpuinfo where there is one)."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return platform.processor() or "unknown"



def paired(server, case, ref_once, pairs):
    """One warm-up each, then `pairs` pairs: ours (`server.ask(case)["s"]`),
    then the reference (`ref_once()` returns seconds). Returns both sides'
    medians and the per-pair ratio tog / reference: median, quartiles,
    min and max, with the load average after the case."""
    import statistics

    server.ask(case)
    ref_once()
    t_ours, t_ref, ratios = [], [], []
    for _ in range(pairs):
        o = server.ask(case)["s"]
        r = ref_once()
        t_ours.append(o)
        t_ref.append(r)
        ratios.append(o / r)
    q = statistics.quantiles(ratios, n=4) if len(ratios) >= 2 else [ratios[0]] * 3
    return {
        "case": case, "tog_median_s": statistics.median(t_ours), "ref_median_s": statistics.median(t_ref),
        "ratio_median": statistics.median(ratios), "ratio_q1": q[0], "ratio_q3": q[2],
        "ratio_min": min(ratios), "ratio_max": max(ratios), "load": " ".join(loadavg()),
    }
