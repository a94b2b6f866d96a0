"""`lhtwin validate`: run a suite (experiments.validation), write the JSON, JUnit, baseline
and report asked for (experiments.validation_output), print every failure."""
from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from lighthouse.errors import InputError
from lighthouse.formats import write_json

from .fanout import cluster
from .validation import PRINT_PER_CASE, read_baseline, run_suite
from .validation_suite import load_suite
from .validation_output import baseline_json, result_json, write_junit, write_report


def run_validation(suite_path, *, junit=None, json_path=None, baseline=None, write_baseline=None,
                   workers=None, scheduler=None, report=None, quiet: bool = False) -> int:
    """`lhtwin validate`: run the suite, write what was asked, print every failure; 0 when
    every case passed, 1 otherwise.  Raises InputError for a bad suite or baseline file, or
    when asked to overwrite the baseline it compares against."""
    suite = load_suite(suite_path)
    if baseline and write_baseline and Path(baseline).resolve() == Path(write_baseline).resolve():
        raise InputError(write_baseline, None, "is the baseline being compared against: write "
                         "the new baseline elsewhere (or run without --baseline)")
    base = read_baseline(baseline) if baseline else None
    outs = [p for p in (junit, json_path, write_baseline) if p]
    for p in outs:
        Path(p).parent.mkdir(parents=True, exist_ok=True)
    with cluster(workers, scheduler) as client, \
            tqdm(total=len(suite.cases), desc=f"validate {suite.name}", unit="case",
                 file=sys.stderr, disable=None, leave=False) as bar:
        res = run_suite(suite, client=client, baseline=base, baseline_path=baseline,
                        progress=bar.update)
    if json_path:
        write_json(json_path, result_json(res))
    if junit:
        write_junit(res, junit)
    if write_baseline:
        write_json(write_baseline, baseline_json(res))
    if report:
        write_report(res, report)
    if not quiet:
        n_ok = sum(v["passed"] for v in res.verdicts.values())
        cpu = sum(r["cpu_s"] for r in res.results)
        print(f"{suite.name}: {n_ok} of {len(res.verdicts)} cases passed in {res.wall_s:.1f} s "
              f"(cases' CPU time {cpu:.1f} s)"
              + (f" (baseline {baseline})" if baseline else ""))
        for name, v in res.verdicts.items():
            for f in v["failed"][:PRINT_PER_CASE]:
                print(f"FAILED {f['message']}")
            if len(v["failed"]) > PRINT_PER_CASE:
                print(f"FAILED {name}: ... and {len(v['failed']) - PRINT_PER_CASE} more "
                      "(every one in --json and --junit)")
        for case, r in zip(suite.cases, res.results):
            if r["error"]:
                print(r["error"], file=sys.stderr)
    return 0 if res.passed else 1
