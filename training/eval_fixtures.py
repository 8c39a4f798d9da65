"""Writes tests/data/eval/: evo's (and the TUM RGB-D evaluate_rpe.py's) numbers for the
published trajectories in ../shared/data and for a synthetic pair committed with them.

    training/.venv/bin/pip install evo            # the fixtures were made with evo 1.38.1
    training/.venv/bin/python training/eval_fixtures.py --tum-script PATH/evaluate_rpe.py

`--tum-script` is the TUM RGB-D benchmark's evaluate_rpe.py as SDEVO ships it
(NAIL-HNU/SDEVO: DEVO/scripts/evaluate_rpe.py, BSD licence, not copied here); it is imported and
its own evaluate_trajectory() is called after random.seed(0), as its __main__ does. Without it
the tum_rpe entries are left out. `--data` defaults to ../shared/data (relative to the repo).

What is computed per case (reference = ground truth, estimate = the published estimate), with
evo's library calls exactly as evo_ape/evo_rpe's command-line code makes them
(evo/cli/ape.py: traj_ref.sync_with(traj_est, max_diff, offset) then main_ape.ape(...)):
  ape.{none,se3,sim3}: evo_ape tum REF EST [-a | -as]          (pose relation trans_part)
  rpe.{trans_part,angle_deg}: evo_rpe tum REF EST -r ...       (delta 1 frame, no alignment)
  rpe_m: evo_rpe tum REF EST --delta 1 --delta_unit m          (consecutive pairs)
  tum_rpe: evaluate_rpe.py --fixed_delta --delta 1 --delta_unit s   (max_pairs 10000)
  tum_rpe_sampled: the same with --max_pairs 100 and 1000 (exercises random.sample)
  tum_rpe_random: without --fixed_delta, --max_pairs 500 (random.randint pairs)
An evo exception (e.g. no matching stamps within 0.01 s) is recorded as {"error": message}.
"""
import argparse
import copy
import hashlib
import importlib.util
import json
import os
import platform
import random
import sys

import numpy as np

import evo
from evo.core import metrics
from evo.core.metrics import PoseRelation, Unit
from evo.main_ape import ape
from evo.main_rpe import rpe
from evo.tools import file_interface

REPO = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
OUT = os.path.join(REPO, "tests", "data", "eval")

ESVO2 = "real/esvo2-results"
ESVO2_CASES = [
    ("rpg/bin", "gt/rpg/bin.txt", "ours/ours_rpg/stamped_traj_estimate_bin.txt"),
    ("rpg/box2", "gt/rpg/box2.txt", "ours/ours_rpg/stamped_traj_estimate_box2.txt"),
    ("rpg/desk2", "gt/rpg/desk2.txt", "ours/ours_rpg/stamped_traj_estimate_desk2.txt"),
    ("rpg/monitor", "gt/rpg/monitor.txt", "ours/ours_rpg/stamped_traj_estimate_monitor.txt"),
    ("rpg/reader", "gt/rpg/reader.txt", "ours/ours_rpg/stamped_traj_estimate_reader.txt"),
] + [
    (f"upenn/indoor{k}", f"gt/upenn/stamped_groundtruth_of_indoorflying{k}.txt",
     f"ours/ours_upenn/stamped_traj_indoor{k}.txt") for k in (1, 2, 3, 4)
] + [
    (f"dsec/{s}", f"gt/dsec/{s}.txt", f"ours/ours_dsec/stamped_traj_estimate{s}.txt")
    for s in ("04a", "04b", "04c", "04d", "04e", "04f", "11a", "11b")
] + [
    (f"vector/{s}", f"gt/vector/{s}.txt", f"ours/ours_vector/{s}.txt")
    for s in ("corner_slow", "desk_normal", "hdr_normal", "robot_normal", "sofa_normal")
] + [
    (f"tum_vie/{s}", f"gt/tum_vie/{s}.txt", f"ours/ours_tum_vie/{s}.txt")
    for s in ("1d_trans", "3d_trans", "6d_trans", "desk", "desk2")
]

SDEVO = "sdevo-calib-gt"
_G = "DEVO/output/gt"
_E = "part_of_results/sdevo"
SDEVO_CASES = [
    (f"rpg/{s}", f"{_G}/rpg/{s}.txt", f"{_E}/rpg/{s}.txt")
    for s in ("bin", "box2", "desk2", "monitor", "reader")
] + [
    ("upenn/flying1_long", f"{_G}/upenn/stamped_groundtruth_of_indoorflying1.txt", f"{_E}/upenn/flying1_long.txt"),
    ("upenn/flying2", f"{_G}/upenn/stamped_groundtruth_of_indoorflying2.txt", f"{_E}/upenn/flying2.txt"),
    ("upenn/flying2_long", f"{_G}/upenn/stamped_groundtruth_of_indoorflying2.txt", f"{_E}/upenn/flying2_long.txt"),
    ("upenn/flying3_long", f"{_G}/upenn/stamped_groundtruth_of_indoorflying3.txt", f"{_E}/upenn/flying3_long.txt"),
    ("vector/cornor_slow", f"{_G}/vector/corner_slow.txt", f"{_E}/vector/cornor_slow.txt"),
] + [
    (f"vector/{s}", f"{_G}/vector/{s}.txt", f"{_E}/vector/{s}.txt")
    for s in ("robot_normal", "desk_normal", "sofa_normal", "hdr_normal")
] + [
    ("vector/corridors_dolly", f"{_G}/vector/corridors_dolly_cam.txt", f"{_E}/vector/corridors_dolly.txt"),
    ("vector/units_dolly", f"{_G}/vector/units_dolly_cam.txt", f"{_E}/vector/units_dolly.txt"),
] + [
    (f"tum_vie/{s}", f"{_G}/tum_vie/{s}.txt", f"{_E}/tum_vie/{s}.txt")
    for s in ("1d_trans", "3d_trans", "6d_trans", "desk", "desk2")
] + [
    (f"DSEC/{s}", f"{_G}/dsec/{s}.txt", f"{_E}/DSEC/{s}.txt")
    for s in ("04a", "04b", "04c", "04d", "04e", "04f", "11a", "11b")
]


def sha256(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def floats(d):
    return {k: float(v) for k, v in d.items()}


def synthetic(out_dir):
    """A 50 Hz ground truth and a 30 Hz estimate (jittered stamps, rotated, shifted, scaled
    by 1.05, noisy), both ours, so the comparison runs without ../shared/data."""
    rng = np.random.default_rng(20241213)

    def quat_xyzw(rotvec):
        th = np.linalg.norm(rotvec)
        if th < 1e-12:
            return np.array([0.0, 0.0, 0.0, 1.0])
        ax = rotvec / th
        return np.concatenate([ax * np.sin(th / 2), [np.cos(th / 2)]])

    def qmul(a, b):
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                         aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])

    def qrot(q, v):
        return qmul(qmul(q, np.concatenate([v, [0.0]])), q * np.array([-1, -1, -1, 1]))[:3]

    def pose(t):
        p = np.array([1.5 * np.sin(0.4 * t), 0.8 * np.sin(0.7 * t + 0.3), 0.2 * t + 0.1 * np.cos(1.1 * t)])
        r = np.array([0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t), 0.6 * t])
        return p, quat_xyzw(r)

    t0 = 1_700_000_000.0
    gt_t = t0 + np.arange(0, 12.0, 0.02)
    est_t = t0 + 0.05 + np.arange(0, 11.0, 1 / 30) + rng.uniform(-0.004, 0.004, size=330)
    est_t.sort()
    q_a = quat_xyzw(np.array([0.1, -0.2, 0.9]))
    t_a = np.array([2.0, -1.0, 0.5])
    gt_lines, est_lines = [], []
    for t in gt_t:
        p, q = pose(t - t0)
        gt_lines.append("%.6f %.9f %.9f %.9f %.9f %.9f %.9f %.9f" % (t, *p, *q))
    for t in est_t:
        p, q = pose(t - t0)
        p = qrot(q_a, p * 1.05) + t_a + rng.normal(0, 0.01, 3)
        q = qmul(q_a, qmul(q, quat_xyzw(rng.normal(0, 0.005, 3))))
        est_lines.append("%.6f %.9f %.9f %.9f %.9f %.9f %.9f %.9f" % (t, *p, *q))
    gt_path = os.path.join(out_dir, "synthetic_gt.tum")
    est_path = os.path.join(out_dir, "synthetic_est.tum")
    with open(gt_path, "w") as f:
        f.write("# synthetic ground truth (training/eval_fixtures.py), 50 Hz\n" + "\n".join(gt_lines) + "\n")
    with open(est_path, "w") as f:
        f.write("# synthetic estimate (training/eval_fixtures.py), ~30 Hz, Sim(3)-distorted and noisy\n"
                + "\n".join(est_lines) + "\n")
    return gt_path, est_path


def evo_case(ref_path, est_path, ref_key, est_key, max_diff=0.01):
    out = {}

    def msg(ex):  # name the inputs by their data-relative paths, not this machine's
        return str(ex).replace(ref_path, ref_key).replace(est_path, est_key)

    ref0 = file_interface.read_tum_trajectory_file(ref_path)
    est0 = file_interface.read_tum_trajectory_file(est_path)
    try:
        ref_s, est_s = ref0.sync_with(est0, max_diff=max_diff, offset_2=0.0)
    except Exception as e:  # evo's SyncException
        out["error"] = msg(e)
        return out
    out["matched_poses"] = int(ref_s.num_poses)
    out["ape"] = {}
    for name, align, scale in (("none", False, False), ("se3", True, False), ("sim3", True, True)):
        r, e = copy.deepcopy(ref_s), copy.deepcopy(est_s)  # ape aligns in place
        try:
            res = ape(r, e, PoseRelation.translation_part, align=align, correct_scale=scale)
            entry = floats(res.stats)
            if align:
                sim3 = res.np_arrays["alignment_transformation_sim3"]
                s = float(np.cbrt(np.linalg.det(sim3[:3, :3])))
                entry["scale"] = s
                entry["rotation"] = (sim3[:3, :3] / s).tolist()
                entry["translation"] = sim3[:3, 3].tolist()
            out["ape"][name] = entry
        except Exception as ex:
            out["ape"][name] = {"error": msg(ex)}
    out["rpe"] = {}
    for name, rel, unit in (("trans_part", PoseRelation.translation_part, Unit.frames),
                            ("angle_deg", PoseRelation.rotation_angle_deg, Unit.frames),
                            ("trans_part_1m", PoseRelation.translation_part, Unit.meters)):
        r, e = copy.deepcopy(ref_s), copy.deepcopy(est_s)
        try:
            res = rpe(r, e, rel, delta=1, delta_unit=unit, rel_delta_tol=0.1, all_pairs=False)
            entry = floats(res.stats)
            entry["pairs"] = int(len(res.np_arrays["error_array"]))
            out["rpe"][name] = entry
        except Exception as ex:
            out["rpe"][name] = {"error": msg(ex)}
    return out


def load_tum_script(path):
    spec = importlib.util.spec_from_file_location("tum_evaluate_rpe", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def tum_case(mod, gt_path, est_path, fixed_delta=True, max_pairs=10000):
    gt = mod.read_trajectory(gt_path)
    est = mod.read_trajectory(est_path)
    random.seed(0)  # as the script's __main__
    try:
        result = mod.evaluate_trajectory(gt, est, max_pairs, fixed_delta, 1.0, "s", 0.0, 1.0)
    except Exception as e:
        return {"error": str(e)}
    a = np.array(result)
    trans, rot = a[:, 4], a[:, 5]
    stats = lambda x: {"rmse": float(np.sqrt(np.dot(x, x) / len(x))), "mean": float(np.mean(x)),
                       "median": float(np.median(x)), "std": float(np.std(x)),
                       "min": float(np.min(x)), "max": float(np.max(x))}
    return {"pairs": int(len(result)), "trans_m": stats(trans),
            "rot_deg": stats(rot * 180.0 / np.pi),
            "t_mean_cm": float(np.mean(trans) * 100), "r_mean_deg": float(np.mean(rot) * 180.0 / np.pi),
            "pair_stamps_sum": float(np.sum(a[:, 0]) + np.sum(a[:, 1]))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.path.join(REPO, "..", "shared", "data"))
    ap.add_argument("--tum-script", help="path of the TUM RGB-D evaluate_rpe.py (SDEVO's copy)")
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    mod = load_tum_script(args.tum_script) if args.tum_script else None

    doc = {
        "generated_by": "training/eval_fixtures.py",
        "evo": evo.__version__ if hasattr(evo, "__version__") else None,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "tum_script_sha256": sha256(args.tum_script) if args.tum_script else None,
        "association_max_diff_s": 0.01,
        "cases": [],
    }
    try:
        from importlib.metadata import version
        doc["evo"] = version("evo")
    except Exception:
        pass

    gt_syn, est_syn = synthetic(args.out)
    groups = [("synthetic", None, [("pair", os.path.relpath(gt_syn, args.out), os.path.relpath(est_syn, args.out))])]
    groups += [("esvo2", ESVO2, ESVO2_CASES), ("sdevo", SDEVO, SDEVO_CASES)]
    for group, folder, cases in groups:
        for name, ref_rel, est_rel in cases:
            if folder is None:
                ref_path, est_path = os.path.join(args.out, ref_rel), os.path.join(args.out, est_rel)
                ref_key, est_key = f"tests/data/eval/{ref_rel}", f"tests/data/eval/{est_rel}"
            else:
                ref_path = os.path.join(args.data, folder, ref_rel)
                est_path = os.path.join(args.data, folder, est_rel)
                ref_key, est_key = f"{folder}/{ref_rel}", f"{folder}/{est_rel}"
                if not (os.path.isfile(ref_path) and os.path.isfile(est_path)):
                    print(f"skip {group}/{name}: input absent", file=sys.stderr)
                    continue
            case = {"name": f"{group}/{name}", "reference": ref_key, "estimate": est_key,
                    "reference_sha256": sha256(ref_path), "estimate_sha256": sha256(est_path)}
            case.update(evo_case(ref_path, est_path, ref_key, est_key))
            if mod is not None:
                case["tum_rpe"] = tum_case(mod, ref_path, est_path)
                if group == "synthetic" or name in ("rpg/bin", "vector/desk_normal"):
                    case["tum_rpe_sampled"] = {str(k): tum_case(mod, ref_path, est_path, True, k) for k in (100, 1000)}
                    case["tum_rpe_random"] = tum_case(mod, ref_path, est_path, False, 500)
            doc["cases"].append(case)
            print(case["name"], case.get("matched_poses", case.get("error")), file=sys.stderr)
    # One case per line: small, and diffs show which case changed.
    cases = doc.pop("cases")
    head = json.dumps(doc, indent=1)[:-2]
    body = ",\n".join("  " + json.dumps(c, separators=(",", ":")) for c in cases)
    with open(os.path.join(args.out, "evo_reference.json"), "w") as f:
        f.write(head + ',\n "cases": [\n' + body + "\n ]\n}\n")


if __name__ == "__main__":
    main()
