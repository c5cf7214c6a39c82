#!/usr/bin/env python3
"""Parses a Prometheus text exposition (stdin) with the reference client's parser (PyPI's
`prometheus_client`) and prints one JSON object: per metric family its type and samples
(name, labels, value). A line it cannot parse makes it exit non-zero. Used by
tests/e2e/metrics.rs."""
import json
import sys

from prometheus_client.parser import text_string_to_metric_families


def main():
    families = {}
    for fam in text_string_to_metric_families(sys.stdin.read()):
        families[fam.name] = {
            "type": fam.type,
            "samples": [
                {"name": s.name, "labels": dict(s.labels), "value": s.value} for s in fam.samples
            ],
        }
    json.dump(families, sys.stdout)


if __name__ == "__main__":
    main()
