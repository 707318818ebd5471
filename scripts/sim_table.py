#!/usr/bin/env python3
"""Simulated drives through the segmenter: the accuracy table and the simulator's speed.

For every scene and sensor: terragrid-sim writes the drive into a temporary folder, then
terragrid-eval scores it (the sensor's configuration fragment, every scan, terrain against
terrain_gt.bin) once per segmentation mode (--modes, default both: terragrid and groundgrid,
one row each, side by side), and once more on the first five scans alone (cold start: column
"first 5 F1"). Terrain columns: RMSE and the share of confident cells (confidence >= 0.1) more
than 0.3 m off, both within 40 m of the vehicle, then the older whole-window figures. With
--speed-only the drives are only cast, --repeat times each (alternating), and the ray-casting
speed that terragrid-sim measures (CPU time of its casting thread, scene.json
ray_cast_scans_per_s) is printed as median and best. With --drives DIR the cast drives are kept
in DIR/SCENE-SENSOR-SCANS and taken from there when present (casting is most of the table's
time; a changed simulator or scene file needs a fresh DIR).

  scripts/sim_table.py [--build build] [--scenes urban,hills,...] [--modes terragrid,groundgrid]
                       [--sensors hdl64e,hdl32e,os1-64,os-128] [--scans N] [--drives DIR]
                       [--set KEY=VALUE ...]
  scripts/sim_table.py --speed-only --sensors hdl64e --repeat 3
"""
import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(cmd):
    result = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if result.returncode != 0:
        sys.exit(f"sim_table: {' '.join(cmd)} failed ({result.returncode}):\n{result.stderr}")
    return result.stdout


def simulate(build, scene, sensor, scans, out):
    cmd = [os.path.join(build, "bin", "terragrid-sim"), "--scene", scene, "--sensor", sensor,
           "--out", out, "--quiet"]
    if scans:
        cmd += ["--scans", str(scans)]
    run(cmd)
    with open(os.path.join(out, "scene.json")) as f:
        return json.load(f)


def evaluate(build, sensor, out, mode, first=False, sets=()):
    config = os.path.join(ROOT, "config", f"{sensor}.json")
    cmd = [os.path.join(build, "bin", "terragrid-eval"), "--sequence", out, "--config", config,
           "--set", f"segmentation.mode={mode}", "--json"]
    for kv in sets:
        cmd += ["--set", kv]
    if first:
        cmd += ["--frames", "0-4"]
    else:
        cmd += ["--terrain-gt", os.path.join(out, "terrain_gt.bin")]
    return json.loads(run(cmd))


def accuracy_row(scene, sensor, mode, info, r, first):
    bands = r["terrain_by_band"]
    rmse = " / ".join("%.2f" % b["rmse_m"] for b in bands)
    coverage = " / ".join("%.2f" % b["coverage"] for b in bands)
    return (f"| {scene} | {sensor} | {mode} | {info['mean_points_per_scan'] / 1000:.0f} "
            f"| {r['f1']:.4f} | {first['f1']:.4f} | {r['precision']:.4f} "
            f"| {r['recall']:.4f} | {r['terrain_rmse_within_m']:.3f} "
            f"| {100 * r['terrain_off_share_within']:.2f} "
            f"| {r['terrain_rmse_m']:.3f} | {r['terrain_mae_m']:.3f} "
            f"| {r['terrain_bias_m']:+.3f} | {r['terrain_coverage']:.3f} "
            f"| {rmse} | {coverage} |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", default=os.path.join(ROOT, "build"))
    ap.add_argument("--scenes",
                    default="urban,hills,slope25,offroad,parked,platform,wavyslope,treeroad")
    ap.add_argument("--sensors", default="hdl64e,hdl32e,os1-64,os-128")
    ap.add_argument("--scans", type=int, default=0, help="default: the scene's drive.scans")
    ap.add_argument("--modes", default="terragrid,groundgrid", help="segmentation modes")
    ap.add_argument("--drives", help="keep the cast drives here and reuse them (not with "
                    "--speed-only)")
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, help="runs per drive with --speed-only")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a configuration key for every evaluation, after the sensor's fragment "
                    "(repeatable; e.g. an ablation: segmentation.terrain_far_level_step_m=5)")
    a = ap.parse_args()
    scenes, sensors, modes = a.scenes.split(","), a.sensors.split(","), a.modes.split(",")
    if a.repeat < 1:
        sys.exit("sim_table: --repeat must be >= 1")
    if a.drives and a.speed_only:
        sys.exit("sim_table: --drives is for the accuracy table (--speed-only casts every time)")
    with tempfile.TemporaryDirectory(prefix="terragrid-sim-") as tmp:
        if a.speed_only:
            speeds = {}
            for _ in range(a.repeat):
                for scene in scenes:
                    for sensor in sensors:
                        out = os.path.join(tmp, f"{scene}-{sensor}")
                        info = simulate(a.build, scene, sensor, a.scans, out)
                        speeds.setdefault((scene, sensor), []).append(
                            info["ray_cast_scans_per_s"])
                        subprocess.run(["rm", "-rf", out], check=True)
            print("| scene | sensor | scans/s (median) | best | ms/scan (median) | runs |")
            print("|---|---|---|---|---|---|")
            for (scene, sensor), v in speeds.items():
                m = statistics.median(v)
                print(f"| {scene} | {sensor} | {m:.1f} | {max(v):.1f} | {1000 / m:.0f} "
                      f"| {' '.join(f'{x:.1f}' for x in v)} |")
            return
        print("| scene | sensor | mode | k points/scan | F1 | first 5 F1 | precision | recall "
              "| RMSE ≤ 40 m | % > 0.3 m off ≤ 40 m | RMSE m | MAE m | bias m | coverage ≤ 40 m "
              "| RMSE by band (0–10 / 10–20 / 20–40 / 40–60 m) | coverage by band |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for scene in scenes:
            for sensor in sensors:
                if a.drives:
                    out = os.path.join(a.drives, f"{scene}-{sensor}-{a.scans or 'all'}")
                    if os.path.exists(os.path.join(out, "scene.json")):
                        with open(os.path.join(out, "scene.json")) as f:
                            info = json.load(f)
                    else:
                        info = simulate(a.build, scene, sensor, a.scans, out)
                else:
                    out = os.path.join(tmp, f"{scene}-{sensor}")
                    info = simulate(a.build, scene, sensor, a.scans, out)
                for mode in modes:
                    row = accuracy_row(scene, sensor, mode, info,
                                       evaluate(a.build, sensor, out, mode, sets=a.set),
                                       evaluate(a.build, sensor, out, mode, first=True,
                                                sets=a.set))
                    print(row, flush=True)
                if not a.drives:
                    subprocess.run(["rm", "-rf", out], check=True)


if __name__ == "__main__":
    main()
