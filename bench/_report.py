"""Render bench/results.json as the results table of docs/performance.md.

    .venv/bin/python bench/_report.py [bench/results.json] [docs/performance.md]

Only the part between ``<!-- results:begin -->`` and ``<!-- results:end -->`` is
replaced; the rest of the document is hand-written. (Underscore name: run_all.py
does not run it as a benchmark.)
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from _common import REPO_ROOT  # noqa: E402

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"


def _fmt(v, unit: str | None = None) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, (int, float)):
        if v != v:  # NaN
            return "nan"
        a = abs(v)
        s = f"{v:.3g}" if (a >= 1e-3 or a == 0) and a < 1e5 else f"{v:.3e}"
        return s
    return str(v)


def _targets(b: dict) -> str:
    out = []
    for t in b.get("targets", []):
        mark = {True: "met", False: "**not met**", None: "n/a"}[t.get("met")]
        on = "ratio" if t["on"] == "ratio" else ("value" if t["on"] == "value" else t["on"])
        thr = t["threshold"]
        thr_s = f"{thr:g}" if isinstance(thr, (int, float)) else str(thr)
        out.append(f"{on} {t['op']} {thr_s}: {mark}")
    return "; ".join(out) if out else "-"


def render(results: dict) -> str:
    m = results.get("machine", {})
    blas = ", ".join(f"{p.get('internal_api')} {p.get('version')} ({p.get('num_threads')} threads)"
                     for p in (m.get("threadpools") or []))
    lines = [
        BEGIN,
        "",
        f"Run of `{results.get('command', 'bench/run_all.py')}` at {results.get('generated_at')} "
        f"(total {results.get('total_wall_time_s', 0):.0f} s).",
        f"Machine: {m.get('cpu_count')} CPUs ({m.get('cpu_model', '?')}), "
        f"{m.get('memory_total_gib', '?')} GiB, Python {m.get('python')}, numpy {m.get('numpy')}, "
        f"scikit-learn {m.get('scikit_learn')}; BLAS: {blas or '?'}; "
        f"load average at the end {', '.join(f'{x:.2f}' for x in (m.get('loadavg') or []))}.",
        "",
        "| figure | ours (median) | spread [min, max] | competitor (median) | ratio | target | script |",
        "|---|---|---|---|---|---|---|",
    ]
    for b in results.get("benchmarks", []):
        if b.get("skipped"):
            lines.append(f"| {b['name']} | skipped: {b['skipped']} | | | | | {b.get('script', '')} |")
            continue
        sp = b.get("spread") or {}
        comp = b.get("competitor") or {}
        unit = b.get("unit") or ""
        lines.append(
            f"| {b['name']} | {_fmt(b.get('value'))} {unit} | [{_fmt(sp.get('min'))}, {_fmt(sp.get('max'))}] "
            f"(n={sp.get('n', '-')}) | {_fmt(comp.get('value'))}{' ' + unit if comp else ''} | "
            f"{_fmt(b.get('ratio'))} | {_targets(b)} | {b.get('script', '')} |")
    lines.append("")
    failed = [r for r in results.get("scripts", []) if r.get("error")]
    if failed:
        lines.append("Scripts that failed in this run:")
        for r in failed:
            lines.append(f"- `{r['script']}`: {r['error']}")
        lines.append("")
    lines.append(END)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    src = argv[0] if argv else os.path.join(REPO_ROOT, "bench", "results.json")
    doc = argv[1] if len(argv) > 1 else os.path.join(REPO_ROOT, "docs", "performance.md")
    with open(src, encoding="utf-8") as f:
        results = json.load(f)
    table = render(results)
    with open(doc, encoding="utf-8") as f:
        text = f.read()
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{doc} has no {BEGIN} ... {END} markers; add them where the table goes")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    tmp = doc + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(head + table + tail)
    os.replace(tmp, doc)
    print(f"wrote the results table of {doc} from {src}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
