"""Accuracy of a set of weights on held-out simulated sequences, through the whole binary:
simulator -> rings -> rectification -> voxels -> network -> tracker -> ATE/RPE against the
simulator's ground truth. Prints a markdown table (standard library only; no torch).

    python3 training/eval_weights.py [--weights W] [--duration 10] [--sdevo target/release/sdevo]

Sequences: the demo's (room, DAVIS240, hand-held, seed 7, 6 s) and the three of the oracle tests
(tests/tracker_oracle.rs: DAVIS346, seed 3: room hand-held, street hand-held, room drone). Seeds
are far from the training cache's (1 000 000 + i), so none of these was seen in training.
`--validation` runs the two validation sequences instead (seeds 50, 51), which choose between
weights; the test sequences only report.
"""
import argparse
import json
import subprocess
import time

SEQUENCES = [("sim:room:davis240:7:handheld", 6.0), ("sim:room:davis346:3:handheld", None),
             ("sim:street:davis346:3:handheld", None), ("sim:room:davis346:3:drone", None)]
# Validation (choosing between weights; never the numbers reported as accuracy).
VALIDATION = [("sim:room:davis240:50:handheld", 6.0), ("sim:street:davis240:51:handheld", 6.0)]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", help="weights file (default: the built-in weights)")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--sdevo", default="target/release/sdevo")
    ap.add_argument("--backend", default="cpu")
    ap.add_argument("--validation", action="store_true", help="the validation sequences instead of the test ones")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="tracker key passed to `sdevo run --set` (repeatable)")
    a = ap.parse_args()
    print("| sequence | frames initialised / stepped | ATE (m) | ATE (% of path) | standing still: ATE (m) | "
          "GT path (m) | estimated path (m) | RPE (cm/s) | wall (s) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for spec, dur in (VALIDATION if a.validation else SEQUENCES):
        d = dur or a.duration
        cmd = [a.sdevo, "run", spec, "--duration", str(d), "--backend", a.backend, "--eval", "--json", "-q"]
        if a.weights:
            cmd += ["--weights", a.weights]
        for kv in a.set:
            cmd += ["--set", kv]
        t0 = time.time()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.time() - t0
        ev = su = None
        for line in p.stdout.splitlines():
            try:
                v = json.loads(line)
            except ValueError:
                continue
            ev = v.get("eval", ev)
            su = v.get("summary", su)
        name = f"{spec} ({d:g} s)"
        if su is None:
            print(f"| {name} | run failed: {p.stderr.strip().splitlines()[-1:]} | | | | | {wall:.0f} |")
            continue
        tracked = f"{su['initialised_frames']} / {su['stepped']}"
        if ev is None:
            why = p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "no evaluation"
            print(f"| {name} | {tracked} | – ({why}) | | | | {wall:.0f} |")
            continue
        rpe = ev.get("rpe_trans_cm_per_s")
        rpe_s = f"{rpe:.2f}" if rpe is not None else "–"
        print(f"| {name} | {tracked} | {ev['ate_rmse_m']:.3f} | {ev['ate_percent_of_path']:.2f} | "
              f"{ev['standstill_ate_m']:.3f} | {ev['gt_path_length_m']:.2f} | {ev['est_path_length_m']:.2f} | "
              f"{rpe_s} | {wall:.0f} |", flush=True)


if __name__ == "__main__":
    main()
