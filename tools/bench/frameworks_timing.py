"""Driver of tools/bench/frameworks_timing.sh (Python standard library only).

For one framework: starts `tog serve` (JSON Lines on stdin/stdout) with the
given flags, and per scene sends one request with the image and its first
question (the cold scene: segmentation, SSF, crops, recognition features and
one query), then QUERIES requests with further questions on the cached scene
(scene_id only: no scene work). Questions are the evaluator's trials of the
scene (from an oracle run's predictions.jsonl), in order, repeated when a
scene has fewer. Records wall times, each answer's per-stage `timings`, the
segment counts, and the server's peak RSS (VmHWM) before it exits.

Usage: frameworks_timing.py NAME SPLIT_DIR TRIALS.jsonl SCENES QUERIES LOG OUT.json -- TOG_SERVE_ARGV...
"""
import json
import os
import statistics
import subprocess
import sys
import threading
import time

from bench_server import cpu_model, loadavg

SCENE_STAGES = ["segment_s", "ssf_crops_s", "recognizer_prepare_s"]
STAGES = ["segment_s", "ssf_crops_s", "recognizer_prepare_s", "recognize_s", "affordance_s", "grasps_s", "query_s"]


def peak_rss_mib(pid):
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def main():
    argv = sys.argv[1:]
    cut = argv.index("--")
    name, split, trials_path, scenes, queries, log_path, out_path = argv[:cut]
    serve = argv[cut + 1:]
    scenes, queries = int(scenes), int(queries)
    ann = json.load(open(os.path.join(split, "annotations.json")))
    files = {im["id"]: os.path.join(split, im["file_name"]) for im in ann["images"]}
    by_scene = {}
    for line in open(trials_path):
        r = json.loads(line)
        by_scene.setdefault(r["image_id"], []).append({"object": r["object"], "task": r["task"]})
    scene_ids = sorted(by_scene)[:scenes]
    if len(scene_ids) < scenes:
        raise SystemExit(f"{name}: the dataset has {len(scene_ids)} scenes with trials, {scenes} asked for")

    log = open(log_path, "w")
    loaded = threading.Event()
    t0 = time.monotonic()
    p = subprocess.Popen(serve, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_loaded = [None]

    def pump():
        for line in p.stderr:
            log.write(line)
            log.flush()
            if "loaded in" in line and t_loaded[0] is None:
                t_loaded[0] = time.monotonic()
                loaded.set()
        loaded.set()

    threading.Thread(target=pump, daemon=True).start()
    loaded.wait()
    if t_loaded[0] is None:
        p.wait()
        raise SystemExit(f"{name}: tog serve exited before loading; see {log_path}")

    def ask(req):
        t = time.monotonic()
        p.stdin.write(json.dumps(req) + "\n")
        p.stdin.flush()
        line = p.stdout.readline()
        wall = time.monotonic() - t
        if not line:
            raise SystemExit(f"{name}: tog serve died; see {log_path}")
        resp = json.loads(line)
        if "error" in resp:
            raise SystemExit(f"{name}: error response {resp['error']}; see {log_path}")
        return wall, resp["results"][0]

    rows = []
    load_s = t_loaded[0] - t0
    load_before = loadavg()
    n = 0
    for k, sid in enumerate(scene_ids):
        qs = by_scene[sid]
        for j in range(1 + queries):
            q = qs[j % len(qs)]
            req = {"id": n, "scene_id": f"s{sid}", "queries": [q]}
            if j == 0:
                req["image"] = files[sid]
            wall, res = ask(req)
            n += 1
            summ = res.get("summary", {})
            rows.append({
                "scene": sid,
                "kind": "cold scene" if j == 0 else ("further query" if j < len(qs) else "repeated query"),
                "object": q["object"],
                "task": q["task"],
                "wall_s": wall,
                "timings": res.get("timings", {}),
                "stages": res.get("stages", {}),
                "segments_raw": summ.get("segments_raw"),
                "segments_kept": summ.get("segments_kept"),
                "candidates": summ.get("candidates"),
                "diagnostics": [d.get("code") for d in res.get("diagnostics", [])],
            })
    rss = peak_rss_mib(p.pid)
    p.stdin.close()
    p.wait()
    result = {
        "framework": name,
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "loadavg_before": load_before,
        "loadavg_after": loadavg(),
        "load_s": load_s,
        "peak_rss_mib": rss,
        "rows": rows,
    }
    json.dump(result, open(out_path, "w"), indent=1)
    cold = [r["wall_s"] for r in rows if r["kind"] == "cold scene"]
    further = [r["wall_s"] for r in rows if r["kind"] != "cold scene"]
    stages = rows[0]["stages"]
    print(f"## {name}: {stages.get('segmenter')} → {stages.get('recognizer')} → {stages.get('affordance')} → {stages.get('proposer')}\n")
    print(f"CPU {result['cpu']}, {result['cores']} cores; load average {' '.join(load_before)} before, "
          f"{' '.join(result['loadavg_after'])} after; networks loaded in {load_s:.2f} s; peak RSS "
          + (f"{rss:.0f} MiB" if rss is not None else "not available (no /proc/PID/status)") + "\n")
    print("| scene | request | question | wall (s) | " + " | ".join(STAGES) + " | segments raw / kept | candidates |")
    print("|---" * (4 + len(STAGES) + 2) + "|")
    for r in rows:
        t = r["timings"]
        # A cached scene's records repeat the scene's once-only cost: shown on the cold row only.
        shown = [s for s in STAGES if r["kind"] == "cold scene" or s not in SCENE_STAGES]
        cells = " | ".join(f"{t[s]:.3f}" if s in t and s in shown else "–" for s in STAGES)
        print(f"| {r['scene']} | {r['kind']} | {r['object']}:{r['task']} | {r['wall_s']:.3f} | {cells} | "
              f"{r['segments_raw']} / {r['segments_kept']} | {r['candidates']} |")
    med = lambda v: f"{statistics.median(v):.3f} s (min {min(v):.3f}, max {max(v):.3f}, n {len(v)})" if v else "none"
    print(f"\ncold scene (request wall): {med(cold)}; further query on the same scene: {med(further)}\n")


if __name__ == "__main__":
    main()
