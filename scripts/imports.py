#!/usr/bin/env python3
"""The file-level import graph of a crate's sources: which module names which through `crate::`
and `super::` paths (test modules left out). Exits 1 and prints each circle when there is one;
`-v` prints the whole graph.

    python3 scripts/imports.py src [-v]
"""
import re
import sys
from pathlib import Path


def modules(root):
    out = {}
    for p in root.rglob("*.rs"):
        parts = list(p.relative_to(root).with_suffix("").parts)
        if parts[-1] == "mod":
            parts = parts[:-1]
        if parts not in (["lib"], ["main"]):
            out["::".join(parts)] = p
    return out


def block_end(text, i):
    """Index just past the brace that closes the one opened before `i`."""
    depth = 1
    while depth and i < len(text):
        depth += {"{": 1, "}": -1}.get(text[i], 0)
        i += 1
    return i


def without_tests(text):
    text = re.sub(r"//[^\n]*", "", text)
    while m := re.search(r"#\[cfg\(test\)\]\s*mod\s+\w+\s*\{", text):
        text = text[: m.start()] + text[block_end(text, m.end()):]
    return text


def paths(text):
    """Every path that starts at `crate` or `super`, with use-tree braces expanded."""
    for m in re.finditer(r"\b(crate|super(?:::super)*)((?:::\w+)*)(::\{)?", text):
        head = m.group(1).split("::") + [s for s in m.group(2).split("::") if s]
        if not m.group(3):
            yield head
            continue
        inner = text[m.end(): block_end(text, m.end()) - 1]
        for item in re.split(r",(?![^{]*\})", inner):
            if sub := re.match(r"[\w:]+", item.strip()):
                yield head + [s for s in sub.group(0).split("::") if s]


def graph(root):
    mods = modules(root)
    edges = {}
    for name, path in mods.items():
        parent = name.split("::")[:-1]
        deps = set()
        for segs in paths(without_tests(path.read_text())):
            if segs[0] == "super":
                ups = segs.count("super")
                base, segs = parent[: len(parent) - (ups - 1)], segs[ups:]
            else:
                base, segs = [], segs[1:]
            full = base + segs
            for n in range(len(full), 0, -1):
                cand = "::".join(full[:n])
                if cand in mods:
                    deps.add(cand)
                    break
        # A module and its own submodules are one unit: no edge between them.
        edges[name] = sorted(
            d for d in deps
            if d != name and not name.startswith(d + "::") and not d.startswith(name + "::")
        )
    return edges


def circles(edges):
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, []):
            if w not in index:
                visit(w)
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
                out.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def main():
    args = [a for a in sys.argv[1:] if a != "-v"]
    edges = graph(Path(args[0] if args else "src"))
    if "-v" in sys.argv:
        for k, v in sorted(edges.items()):
            print(f"{k} -> {', '.join(v)}")
    found = circles(edges)
    for c in found:
        print("import circle:", " <-> ".join(c))
    if not found:
        print(f"{len(edges)} modules, no import circle")
    sys.exit(1 if found else 0)


if __name__ == "__main__":
    main()
