"""What a validation run writes: the JSON of every figure, the baseline, the JUnit file
(junitparser) and the Markdown report with its plots."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from visualisation.validation import case_figure

from . import validation_figures as reg
from .validation import SuiteResult, _expand, _fmt


def _plain(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v)
    return v


def result_json(res: SuiteResult) -> dict:
    """{"suite", "passed", "wall_s", "cases": {NAME: {"passed", "figures", "failed", ...}}}"""
    cases = {}
    for case, r in zip(res.suite.cases, res.results):
        v = res.verdicts[case.name]
        cases[case.name] = {"passed": v["passed"],
                            "figures": {k: _plain(x) for k, x in sorted(r["figures"].items())},
                            "failed": v["failed"], "error": r["error"],
                            "thresholds": {"max": case.max, "min": case.min},
                            "baseline_notes": v["baseline_notes"], "wall_s": r["wall_s"],
                            "cpu_s": r["cpu_s"],
                            "description": case.description}
    return {"format": "lhtwin-validation", "suite": str(res.suite.path), "name": res.suite.name,
            "passed": res.passed, "baseline": res.baseline, "wall_s": res.wall_s, "cases": cases}


def baseline_json(res: SuiteResult) -> dict:
    return {"format": "lhtwin-validation-baseline", "suite": res.suite.name,
            "note": "written by lhtwin validate --write-baseline; docs/validation.md",
            "cases": {c.name: {"figures": {k: _plain(x) for k, x in sorted(r["figures"].items())}}
                      for c, r in zip(res.suite.cases, res.results) if not r["error"]}}


def write_junit(res: SuiteResult, path) -> None:
    """One testsuite, one testcase per case and threshold group (max, min, baseline; run when
    the case has none), each failure with its messages."""
    from junitparser import Error, Failure, JUnitXml, TestCase, TestSuite
    ts = TestSuite(res.suite.name)
    for case, r in zip(res.suite.cases, res.results):
        v = res.verdicts[case.name]
        groups = ["run"] if r["error"] else v["groups"]
        for g in groups:
            tc = TestCase(f"{case.name}.{g}", classname=f"validation.{res.suite.name}.{case.name}",
                          time=round(r["wall_s"], 3) if g == groups[0] else 0.0)
            if r["error"]:
                e = Error(v["failed"][0]["message"], "error")
                e.text = r["error"]
                tc.result = [e]
            else:
                msgs = [f["message"] for f in v["failed"] if f["group"] == g]
                if msgs:
                    fl = Failure("; ".join(msgs), "threshold" if g != "baseline" else "baseline")
                    fl.text = "\n".join(msgs)
                    tc.result = [fl]
            ts.add_testcase(tc)
    ts.update_statistics()
    xml = JUnitXml()
    xml.add_testsuite(ts)
    xml.write(str(path), pretty=True)


def write_report(res: SuiteResult, out_dir) -> Path:
    """report.md and one PNG per case (error over time; per-node figures against the
    thresholds) in out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# Validation: {res.suite.name}", "",
             f"{'PASSED' if res.passed else 'FAILED'}: {sum(v['passed'] for v in res.verdicts.values())}"
             f" of {len(res.verdicts)} cases passed; {res.wall_s:.0f} s wall, "
             f"{sum(r['cpu_s'] for r in res.results):.0f} s CPU in the cases"
             + (f"; baseline {res.baseline}" if res.baseline else "; no baseline"), "",
             "| case | passed | ok_fraction | angles_fraction | worst node rotation rmse (deg) | "
             "worst node position rmse (mm) | wall (s) | CPU (s) |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for case, r in zip(res.suite.cases, res.results):
        f = r["figures"]
        rot = [f.get(f"{n}.rotation.rmse_deg") for n in case.nodes]
        pos = [np.sqrt(sum(f.get(f"{n}.{d}.rmse_mm") ** 2 for d in "XYZ"))
               for n in case.nodes if f.get(f"{n}.X.rmse_mm") is not None]
        rot = [x for x in rot if x is not None]
        lines.append(f"| {case.name} | {'yes' if res.verdicts[case.name]['passed'] else '**no**'} "
                     f"| {_fmt(f.get('ok_fraction'), '-')} | {_fmt(f.get('angles_fraction'), '-')} | "
                     f"{_fmt(max(rot)) if rot else '-'} | {_fmt(max(pos)) if pos else '-'} | "
                     f"{r['wall_s']:.1f} | {r['cpu_s']:.1f} |")
    fails = res.failures()
    if fails:
        lines += ["", "## Failures", ""] + [f"- {m}" for m in fails]
    lines += ["", "## Cases", ""]
    for case, r in zip(res.suite.cases, res.results):
        lines += [f"### {case.name}", "", case.description or "", ""]
        if r["error"]:
            lines += ["```", r["error"], "```", ""]
            continue
        bars = {}
        for group, table in (("max", case.max), ("min", case.min)):
            for pattern, limit in table.items():
                names = _expand(pattern, case.nodes)
                if pattern.partition(".")[2] in reg.NODE_FIGURES and pattern not in reg.CASE_FIGURES:
                    fig = pattern.partition(".")[2]
                    for name in names:
                        bars.setdefault(fig, {"limits": {}, "values": {}})
                        bars[fig]["values"][name.partition(".")[0]] = r["figures"].get(name)
                        key = f"{group} {name.partition('.')[0]}"
                        old = bars[fig]["limits"].get(key)     # NODE.x and *.x: the tighter
                        bars[fig]["limits"][key] = limit if old is None else \
                            (min(old, limit) if group == "max" else max(old, limit))
        if r["series"]:
            png = case_figure(r["series"], bars, out / f"{case.name}.png", title=case.name)
            lines += [f"![{case.name}]({png.name})", ""]
        checked = [f"{k} <= {v:g}" for k, v in case.max.items()] + \
                  [f"{k} >= {v:g}" for k, v in case.min.items()]
        if checked:
            lines += ["Thresholds: " + ", ".join(f"`{c}`" for c in checked), ""]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
