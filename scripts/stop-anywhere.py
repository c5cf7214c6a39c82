#!/usr/bin/env python3
"""Does a follower stop short of a leader that stops anywhere? Cuts the thesis route after
each statement k (3..17), ends it with `stop`, and runs `convoy sim` (lockstep) for seeds 1-3
with the given preset; prints the runs with a contact, the count, and the smallest
footprint-to-footprint clearance (`min_clearance_m`, ground truth) over all runs.

    scripts/stop-anywhere.py [--preset thesis|v2] [--robots thesis-lab|FILE.json]
                             [--robot-spread] [--no-guard] [--convoy target/release/convoy]
"""
import argparse
import json
import os
import re
import subprocess
import tempfile

here = os.path.dirname(os.path.abspath(__file__))
ap = argparse.ArgumentParser()
ap.add_argument("--preset", default="thesis")
ap.add_argument("--robots", help="robot profiles (convoy sim --robots)")
ap.add_argument("--robot-spread", action="store_true", help="convoy sim --robot-spread")
ap.add_argument("--no-guard", action="store_true", help="convoy sim --no-guard")
ap.add_argument("--convoy", default=os.path.join(here, "..", "target", "release", "convoy"))
args = ap.parse_args()

source = open(os.path.join(here, "..", "proto", "src", "smrcl", "program.rs")).read()
route = re.search(r'pub const THESIS_ROUTE: &str = "(.*?)";', source, re.S).group(1)
lines = [l for l in route.replace('\\"', '"').splitlines() if l.strip()]
extra = []
if args.robots:
    extra += ["--robots", args.robots]
if args.robot_spread:
    extra += ["--robot-spread"]
if args.no_guard:
    extra += ["--no-guard"]
runs = contacts = interventions = 0
smallest = None
with tempfile.TemporaryDirectory() as d:
    for k in range(3, len(lines)):
        path = os.path.join(d, f"cut{k}.smr")
        with open(path, "w") as f:
            f.write("\n".join(lines[:k] + ["stop"]) + "\n")
        for seed in (1, 2, 3):
            out = subprocess.run(
                [args.convoy, "sim", "--route", path, "--followers", "3",
                 "--preset", args.preset, "--seed", str(seed), "--json"] + extra,
                capture_output=True, text=True, check=True)
            report = json.loads(out.stdout)
            runs += 1
            for f in report["followers"]:
                interventions += f.get("guard_interventions", 0)
                c = f.get("min_clearance_m")
                if c is not None and (smallest is None or c < smallest[0]):
                    smallest = (c, k, seed, f["robot"])
            if report["collisions"]:
                contacts += 1
                first = [l for l in out.stderr.splitlines() if l.startswith("contact")][:1]
                print(f"cut after statement {k}, seed {seed}: {report['collisions']} contact(s), {first[0] if first else ''}")
label = " ".join([args.preset] + extra)
print(f"{label}: {contacts} of {runs} runs with a contact; {interventions} guard interventions")
if smallest:
    print(f"smallest min_clearance_m {smallest[0]:.3f} (cut after statement {smallest[1]}, seed {smallest[2]}, {smallest[3]})")
