#!/usr/bin/env python3
"""Lists the source files of each crate that import each other, directly or around a circle.

A file imports a module when it names `crate::m` (or `super::m` from a child module); the
module's file is src/m.rs or src/m/mod.rs. Exits 1 if any circle is found.

For server/src it also counts the imports that run back up its floors (rules < model and error
< store < state < services < http < lib.rs; a module not yet in a floor's folder counts as a
service), naming an item of lib.rs (`crate::Shared`) as importing lib.rs, and prints each.
"""
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent


def module_of(src: pathlib.Path, f: pathlib.Path) -> tuple:
    rel = f.relative_to(src).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] in ("mod", "lib", "main"):
        parts = parts[:-1]
    return tuple(parts)


def crate_graph(src: pathlib.Path):
    files = {module_of(src, f): f for f in src.rglob("*.rs")}
    edges = {m: set() for m in files}
    for m, f in files.items():
        text = f.read_text()
        text = re.split(r"#\[cfg\(test\)\]\s*mod tests", text)[0]
        refs = set()
        # `crate::{a, b::c}` names a and b as if written out one by one.
        for base, prefix, group in re.findall(r"\b(crate|super)((?:::\w+)*)::\{([^{}]*)\}", text):
            for item in group.split(","):
                head = item.strip().split("::")[0]
                if head and head != "self":
                    text += f"\n{base}{prefix}::{head}\n"
        for path in re.findall(r"\bcrate((?:::\w+)+)", text):
            refs.add(tuple(path.strip(":").split("::")))
        parent = m[:-1]
        for path in re.findall(r"\bsuper((?:::\w+)+)", text):
            refs.add(parent + tuple(path.strip(":").split("::")))
        for child in re.findall(r"^\s*(?:pub(?:\(\w+\))?\s+)?mod\s+(\w+)\s*;", text, re.M):
            if re.search(r"(?<![:\w])" + child + r"::", text):
                refs.add(m + (child,))
        for r in refs:
            # the longest prefix of the path that is a module file
            for k in range(len(r), 0, -1):
                if r[:k] in files and r[:k] != m:
                    # a child importing its parent module's items is not a circle by itself
                    edges[m].add(r[:k])
                    break
    return files, edges


# server/src's floors, low to high; a module outside these folders counts as a service.
SERVER_FLOORS = {"rules": 0, "model": 1, "error": 1, "store": 2, "state": 3, "services": 4, "http": 5}
LIB_FLOOR = 6


def server_floor(m: tuple) -> int:
    return SERVER_FLOORS.get(m[0], 4) if m else LIB_FLOOR


def back_up_imports(src: pathlib.Path, files, edges):
    """(importer, imported) pairs of server/src that run back up its floors."""
    out = []
    for m, f in files.items():
        targets = set(edges[m])
        text = re.split(r"#\[cfg\(test\)\]\s*mod tests", f.read_text())[0]
        # an item of lib.rs: `crate::Name` whose first part is no module
        for head in re.findall(r"\bcrate::(\w+)", text):
            if (head,) not in files and m != ():
                targets.add(())
        for t in targets:
            if server_floor(t) > server_floor(m):
                out.append((str(files[m].relative_to(ROOT)), str(files[t].relative_to(ROOT)) if t in files else "server/src/lib.rs"))
    return sorted(set(out))


def cycles(edges):
    index, low, stack, on, out, n = {}, {}, [], set(), [], [0]

    def strong(v):
        index[v] = low[v] = n[0]
        n[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    sys.setrecursionlimit(10000)
    for v in edges:
        if v not in index:
            strong(v)
    return out


def main():
    found = 0
    srcs = [p.parent for p in ROOT.glob("*/Cargo.toml")] + [ROOT]
    for crate in sorted(srcs):
        src = crate / "src"
        if not src.is_dir():
            continue
        files, edges = crate_graph(src)
        if crate.name == "server":
            ups = back_up_imports(src, files, edges)
            for a, b in ups:
                print(f"back up: {a} -> {b}")
            print(f"{len(ups)} server imports back up its floors")
        for comp in cycles(edges):
            found += 1
            names = sorted(str(files[m].relative_to(ROOT)) for m in comp)
            print("circle: " + " <-> ".join(names))
    print(f"{found} import circles")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
