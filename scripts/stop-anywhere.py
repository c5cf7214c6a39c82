#!/usr/bin/env python3
"""Does a follower stop short of a leader that stops anywhere? Cuts the thesis route after
each statement k (3..17), ends it with `stop`, and runs `convoy sim` (lockstep) for seeds 1-3
with the given preset; prints the runs with a contact and the count.

    scripts/stop-anywhere.py [--preset thesis|v2] [--convoy target/release/convoy]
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
ap.add_argument("--convoy", default=os.path.join(here, "..", "target", "release", "convoy"))
args = ap.parse_args()

source = open(os.path.join(here, "..", "proto", "src", "smrcl", "program.rs")).read()
route = re.search(r'pub const THESIS_ROUTE: &str = "(.*?)";', source, re.S).group(1)
lines = [l for l in route.replace('\\"', '"').splitlines() if l.strip()]
runs = contacts = 0
with tempfile.TemporaryDirectory() as d:
    for k in range(3, len(lines)):
        path = os.path.join(d, f"cut{k}.smr")
        with open(path, "w") as f:
            f.write("\n".join(lines[:k] + ["stop"]) + "\n")
        for seed in (1, 2, 3):
            out = subprocess.run(
                [args.convoy, "sim", "--route", path, "--followers", "3",
                 "--preset", args.preset, "--seed", str(seed), "--json"],
                capture_output=True, text=True, check=True)
            report = json.loads(out.stdout)
            runs += 1
            if report["collisions"]:
                contacts += 1
                first = [l for l in out.stderr.splitlines() if l.startswith("contact")][:1]
                print(f"cut after statement {k}, seed {seed}: {report['collisions']} contact(s), {first[0] if first else ''}")
print(f"{args.preset}: {contacts} of {runs} runs with a contact")
