"""The `btbench` command: list, run, nightly, report, compare, paper, check-method, new-method."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from btbench import check, paper, registry, report, runner, suite, template
from btbench.errors import BtbenchError
from btbench.method import describe_params
from btbench.storage import complete_runs

DEFAULT_RESULTS = Path("results") / "runs"


def _list(args: argparse.Namespace) -> int:
    print("methods:")
    for name in registry.method_names():
        cls = registry.method_class(name)
        print(f"  {name:<20} {cls().describe()}")
        for pname, ptype, default, doc in describe_params(cls):
            print(f"  {'':<20}   {pname} ({ptype}, default {default}): {doc}")
    print("tasks:")
    for name in registry.task_names():
        task = registry.task(name)
        given = ", ".join(sorted(task.given_controllers))
        extra = f" [given controllers: {given}]" if given else ""
        print(f"  {name:<20} {task.description}{extra}")
    for name in registry.family_names():
        factory = registry.family(name)
        # A family of open-ended variants says how to write one; the others list theirs.
        listed = f"task family of {len(factory.variants)}: {', '.join(factory.variants)}"
        print(f"  {name + ':<variant>':<20} {getattr(factory, 'variant_help', listed)}")
    print("suites:")
    for name, path in sorted(suite.builtin_suites().items()):
        print(f"  {name:<20} {suite.load(str(path)).description}")
    return 0


def _run(args: argparse.Namespace) -> int:
    loaded = suite.load(args.suite)
    out = Path(args.out) if args.out else DEFAULT_RESULTS / suite.slug(loaded.name)
    return _sweep(loaded, out, args)


def _sweep(loaded: suite.Suite, out: Path, args: argparse.Namespace) -> int:
    """Run (or resume) a suite's tier into `out`; 0 if every run finished, 1 if one failed."""
    t0 = time.perf_counter()
    try:
        results = runner.run_suite(
            loaded,
            out,
            tier=args.tier,
            workers=args.workers,
            rerun_stale=args.rerun_stale,
            save_models=args.save_models,
            seed_batch=args.seed_batch,
            executor=args.executor,
            address=args.address,
        )
    except runner.SweepInterrupted as stopped:
        print(f"btbench: {stopped}", file=sys.stderr)
        return 128 + stopped.signum
    seconds = time.perf_counter() - t0
    done = sum(r.status == "complete" for r in results)
    skipped = sum(r.status == "skipped" for r in results)
    claimed = sum(r.status == "claimed" for r in results)
    failed = [r for r in results if r.status == "failed"]
    elsewhere = f"{claimed} being run by another process, " if claimed else ""
    print(
        f"{loaded.name} [{args.tier}]: {len(results)} runs: {done} completed now, "
        f"{skipped} already complete, {elsewhere}{len(failed)} failed; {seconds:.1f} s -> {out}"
    )
    for r in failed:
        print(f"failed: {r.cell.path}: {r.error}", file=sys.stderr)
    return 1 if failed else 0


def _report(args: argparse.Namespace) -> int:
    made = report.write([Path(d) for d in args.run_dir], Path(args.out) if args.out else None)
    print(made.markdown.read_text())
    print(f"wrote {made.markdown}, {made.csv} and {len(made.figures)} figures")
    return 0


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _run_options(cmd: argparse.ArgumentParser) -> None:
    cmd.add_argument(
        "--workers",
        type=_positive,
        default=None,
        help="parallel runs or seed groups (default: CPUs; with --address, the cluster's CPUs)",
    )
    cmd.add_argument(
        "--seed-batch",
        type=_positive,
        default=runner.SEED_BATCH,
        metavar="K",
        help="train runs that differ only in seed together, K at most (default "
        f"{runner.SEED_BATCH}; 1: one run at a time)",
    )
    cmd.add_argument(
        "--executor",
        default="local",
        choices=runner.EXECUTORS,
        help="local: worker processes here; ray: one Ray task per seed group (pip install "
        '-e ".[ray]")',
    )
    cmd.add_argument(
        "--address",
        help="with --executor ray: the Ray cluster to run on (default: a local Ray instance); "
        "--out must be storage its nodes share",
    )
    cmd.add_argument(
        "--rerun-stale",
        action="store_true",
        help="redo finished runs whose settings differ from the suite's (default: refuse)",
    )
    cmd.add_argument(
        "--save-models",
        action="store_true",
        help="also save each run's trained models under RUN/models/ (large; nothing reads them)",
    )


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="btbench", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="methods, tasks and suites").set_defaults(func=_list)
    run = sub.add_parser("run", help="run a suite (a built-in name or a .toml file)")
    run.add_argument("suite")
    run.add_argument("--tier", default="smoke", choices=suite.TIERS)
    run.add_argument("--out", help=f"sweep folder (default {DEFAULT_RESULTS}/SUITE); reruns resume")
    _run_options(run)
    run.set_defaults(func=_run)
    nightly = sub.add_parser(
        "nightly", help="run suites, report them and compare each against its reference"
    )
    nightly.add_argument(
        "suites",
        nargs="*",
        metavar="SUITE",
        help="suites to run (default: the built-in ones with a reference at the tier)",
    )
    nightly.add_argument("--tier", default="nightly", choices=suite.TIERS)
    nightly.add_argument(
        "--out", default=str(DEFAULT_RESULTS), help="sweeps go to OUT/SUITE-TIER (they resume)"
    )
    nightly.add_argument(
        "--references",
        default=str(Path("results") / "reference"),
        help="references at REFERENCES/SUITE-TIER (default results/reference)",
    )
    nightly.add_argument("--alpha", type=float, default=0.01, help="one-sided level (0.01)")
    _run_options(nightly)
    nightly.set_defaults(func=_nightly)
    rep = sub.add_parser("report", help="tables and figures from finished runs")
    rep.add_argument("run_dir", nargs="+", help="sweep folders; several join one report")
    rep.add_argument("--out", help="where to write (default: the first RUN_DIR)")
    rep.set_defaults(func=_report)
    cmp = sub.add_parser(
        "compare", help="regression / improvement / no change of a candidate against a reference"
    )
    cmp.add_argument(
        "reference", help="the reference's sweep or results folder (or pytest-benchmark JSON)"
    )
    cmp.add_argument(
        "candidate", help="the candidate's sweep or results folder (or pytest-benchmark JSON)"
    )
    cmp.add_argument("--alpha", type=float, default=0.01, help="one-sided level (default 0.01)")
    cmp.add_argument(
        "--min-effect",
        action="append",
        default=[],
        metavar="METRIC=VALUE",
        help="smallest change that counts, e.g. 'success rate=0.05' (defaults: success rate "
        "0.05, accumulated reward 0.1); the reference's seed spread counts when larger",
    )
    cmp.add_argument("--out", help="where verdict.md and verdict.json go (default: CANDIDATE)")
    cmp.set_defaults(func=_compare)
    pap = sub.add_parser("paper", help="the reproduction report (LaTeX) from stored results")
    pap.add_argument(
        "result_dir",
        nargs="*",
        metavar="RESULT_DIR",
        help=f"results folders (default: those under {paper.DEFAULT_REFERENCES} with run folders)",
    )
    pap.add_argument("--out", default="paper", help="where main.tex, tables/, figures/ go")
    pap.add_argument("--pdf", action="store_true", help="also build main.pdf with latexmk")
    pap.set_defaults(func=_paper)
    chk = sub.add_parser(
        "check-method", help="conformance checks of a method plugin (pass / fail per check)"
    )
    chk.add_argument("name", help="the method's registered name (btbench list)")
    chk.set_defaults(func=_check_method)
    new = sub.add_parser("new-method", help="write a working method plugin package to start from")
    new.add_argument("name", help="the method's name, e.g. toll-chained")
    new.add_argument("--out", help="the package folder (default: btbench-NAME)")
    new.set_defaults(func=_new_method)
    return p


def _new_method(args: argparse.Namespace) -> int:
    out = Path(args.out or f"btbench-{args.name}")
    written = template.write(args.name, out)
    print(f"wrote {', '.join(str(p) for p in written)}")
    print(f"next: pip install -e {out} && btbench check-method {args.name}")
    return 0


def _check_method(args: argparse.Namespace) -> int:
    import tempfile

    with tempfile.TemporaryDirectory(prefix="btbench-check-") as work:
        checks = check.check_method(args.name, Path(work))
    for item in checks:
        print(_one_line(item.line()))
    failed = sum(not c.passed for c in checks)
    print(f"{args.name}: {len(checks) - failed} of {len(checks)} checks passed")
    return 1 if failed else 0


def _paper(args: argparse.Namespace) -> int:
    made = paper.write([Path(d) for d in args.result_dir] or None, Path(args.out))
    print(f"wrote {made.main}, {len(made.tables)} tables and {len(made.figures)} figures")
    if args.pdf:
        built = paper.build_pdf(made.main)
        print(f"wrote {built.pdf} ({built.pages} pages)")
    return 0


def _say_regressions(regressed: list) -> None:
    for v in regressed:
        print(
            f"btbench: regression: {v.task} / {v.configuration} / {v.metric}: "
            f"{v.reference:.4g} -> {v.candidate:.4g} ({v.test})",
            file=sys.stderr,
        )


def _nightly(args: argparse.Namespace) -> int:
    """Per suite: run (resuming), report, compare against its committed reference; the verdict
    beside the report. 1 if a run failed or anything regressed."""
    from btbench import compare

    references = Path(args.references)
    names = args.suites or [
        name
        for name in suite.builtin_suites()
        if complete_runs(references / f"{suite.slug(name)}-{args.tier}")
    ]
    if not names:
        raise BtbenchError(
            f"no built-in suite has a reference with run folders at tier {args.tier} in "
            f"{references}"
        )
    planned = []
    for name in names:  # every reference checked before anything runs
        loaded = suite.load(name)
        label = f"{suite.slug(loaded.name)}-{args.tier}"
        reference = references / label
        if not complete_runs(reference) and complete_runs(references / suite.slug(loaded.name)):
            reference = references / suite.slug(loaded.name)  # an exact suite's one reference
        if not complete_runs(reference):
            raise BtbenchError(
                f"no reference for {loaded.name} at tier {args.tier}: no finished run folders "
                f"in {reference}"
            )
        planned.append((loaded, label, reference))
    code = 0
    for loaded, label, reference in planned:
        out = Path(args.out) / label
        code = max(code, _sweep(loaded, out, args))
        report.write([out])
        verdicts = compare.compare(reference, out, args.alpha)
        meta = {"reference": str(reference), "candidate": str(out), "alpha": args.alpha}
        md, _ = compare.write(verdicts, out, meta)
        regressed = compare.regressions(verdicts)
        _say_regressions(regressed)
        print(
            f"{loaded.name} [{args.tier}]: {len(regressed)} regression(s) in {len(verdicts)} "
            f"verdicts against {reference} -> {md}"
        )
        code = max(code, 1 if regressed else 0)
    return code


def _compare(args: argparse.Namespace) -> int:
    from btbench import compare

    effects = {}
    for item in args.min_effect:
        name, sep, value = item.rpartition("=")
        name = name.replace("_", " ")
        if not sep or name not in [*compare.LEARNED, compare.VF]:
            known = [*compare.LEARNED, compare.VF]
            raise BtbenchError(f"--min-effect {item!r}: expected METRIC=VALUE, METRIC in {known}")
        try:
            effects[name] = float(value)
        except ValueError as exc:
            raise BtbenchError(f"--min-effect {item!r}: {value!r} is not a number") from exc
    reference, candidate = Path(args.reference), Path(args.candidate)
    benchmarks = all(p.suffix == ".json" and p.is_file() for p in (reference, candidate))
    for path in (reference, candidate):
        if not benchmarks and not path.is_dir():
            raise BtbenchError(f"{str(path)!r} is neither a results folder nor benchmark JSON")
    if benchmarks:
        verdicts = compare.compare_benchmarks(reference, candidate)
    else:
        verdicts = compare.compare(reference, candidate, args.alpha, effects)
    if benchmarks and not args.out:
        args.out = str(candidate.parent)
    meta = {"reference": str(reference), "candidate": str(candidate), "alpha": args.alpha}
    md, js = compare.write(verdicts, Path(args.out or candidate), meta | {"min_effect": effects})
    print(compare.markdown(verdicts), end="")
    _say_regressions(compare.regressions(verdicts))
    print(f"wrote {md} and {js}")
    return 1 if compare.regressions(verdicts) else 0


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except BtbenchError as exc:
        print(f"btbench: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before a sweep's own handler is in place (loading, parsing)
        print("btbench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `btbench list | head`: the reader left, nothing is wrong
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _one_line(text: str) -> str:
    return " ".join(text.splitlines())


if __name__ == "__main__":
    sys.exit(main())
