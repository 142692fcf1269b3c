"""``spatialkey bench``: run the benchmark sections of `driver.bench`.

As text, each section as it ends: its headline (the figure, its baseline, the ratio,
the goal and a verdict: met, missed, or info where no goal is set), then a few
details indented below; a section that declares no headline shows all its figures.
``--json`` prints every figure of every section, with the headlines, at the end.

Ctrl-C, SIGTERM and SIGHUP stop it at once, wherever a section is (`signals.at_once`:
there is no figure to end in order), and every process it started (simulators,
``perform`` runs, CPU burners) is ended before it exits, 128 + the signal, with one line
naming the sections finished. Run in a terminal, ``q`` stops it the same way and exits 0.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator

_HIDDEN = ("headlines", "verdict")


def section_titles() -> dict[str, str]:
    """{section name: title} of every bench section, read from the modules' source (not
    imported, and only the assignments parsed: --help stays quick)."""
    import ast
    import re
    from pathlib import Path

    # `NAME = ...` / `TITLE = ...` at the start of a line, up to the next top-level line.
    assignment = re.compile(r"^(NAME|TITLE) = (.*?)(?=^\S)", re.M | re.S)
    titles = {}
    for path in sorted((Path(__file__).resolve().parents[1] / "bench").glob("[!_]*.py")):
        values = {}
        for key, text in assignment.findall(path.read_text(encoding="utf-8")):
            try:
                values[key] = ast.literal_eval(text.strip())
            except (ValueError, SyntaxError):
                continue
        if "NAME" in values:
            titles[values["NAME"]] = values.get("TITLE", "")
    return titles


def register(sub) -> None:
    import argparse

    listed = "\n".join(f"  {name:<11} {title}" for name, title in section_titles().items())
    p = sub.add_parser("bench", help="measure performance: each section's headline figure "
                                     "against its baseline and goal, then details",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Each section prints its headline figure against a baseline "
                                   "measured in the same run, the goal and a verdict.\n\n"
                                   f"sections (--only SECTION, repeatable):\n{listed}")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: every figure, and each section's headlines")
    p.add_argument("--only", action="append", metavar="SECTION", help="run only this section (repeatable; the sections are listed above)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (for smoke tests)")
    p.set_defaults(func=_run)


def section_lines(name: str, module, figures: dict) -> list[str]:
    """One section as text: title, headlines, details (or every figure without one)."""
    from driver.bench import fmt, headlines_of, section_verdict

    title = getattr(module, "TITLE", name)
    if figures.get("verdict") == "failed":
        return [f"{name}: {title}   => FAILED", f"  {figures['error']}"]
    heads, problem = headlines_of(module, figures)
    if not heads:
        lines = [f"{name}: {title}", f"  ({problem or 'no headline declared'}; all figures)"]
        lines += [f"    {key:<32} {fmt(value)}" for key, value in figures.items()
                  if key not in _HIDDEN]
        return lines
    lines = [f"{name}: {title}   => {section_verdict(heads).upper()}"]
    width = max((len(label) for head in heads for label, _ in head.details), default=0)
    for head in heads:
        lines += [f"  {line}" for line in head.lines()]
        lines += [f"      {label:<{width}}  {text}" for label, text in head.details]
    return lines


def _run(args) -> int:
    from driver import bench, signals
    from driver.bench._children import descendants, end_descendants

    counts: dict[str, int] = {}
    done: dict[str, dict] = {}

    def show(name, module, figures):
        done[name] = figures
        counts[figures["verdict"]] = counts.get(figures["verdict"], 0) + 1
        if not args.json:
            print("\n".join(section_lines(name, module, figures)) + "\n", flush=True)

    if not args.json:
        print(f"spatialkey bench{' --quick' if args.quick else ''}: load average "
              f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; every ratio is against a "
              "baseline measured in the same run\n", flush=True)
    before = descendants(os.getpid())  # not ours to end (bench run inside another program)
    with _QuitOnQ() as q:
        try:
            with signals.at_once() as stop, q.watching():
                results = bench.run(only=args.only, quick=args.quick, on_section=show)
        except BaseException:
            if stop.signum is None:
                raise
            # What a section's own cleanup did not end (it was cut short) ends here; later
            # stop signals are absorbed (the command is ending).
            end_descendants(spare=before)
            if args.json:
                print(json.dumps(done, indent=2, sort_keys=True, ensure_ascii=False))
            how = "q" if q.pressed else signals.describe(stop.signum)
            signals.printed(f"spatialkey bench: stopped ({how}) after {len(done)} "
                            f"section(s): {', '.join(done) or 'none finished'}", file=sys.stderr)
            return 0 if q.pressed else signals.exit_status(stop.signum)
    if args.json:
        print(json.dumps(results, indent=2, sort_keys=True, ensure_ascii=False))
        return 1 if any(f["verdict"] == "failed" for f in results.values()) else 0
    summary = ", ".join(f"{counts[v]} {v}" for v in ("met", "missed", "info", "failed")
                        if v in counts)
    print(f"{len(results)} section(s): {summary} (goals are for a quiet machine)")
    if "failed" in counts:
        failed = [name for name, f in results.items() if f["verdict"] == "failed"]
        print(f"spatialkey bench: section(s) {', '.join(failed)} failed (see above)",
              file=sys.stderr)
        return 1
    return 0


class _QuitOnQ:
    """The terminal's q (`driver.input.QuitKey`) while the sections run: a thread watches
    for it and stops the run as Ctrl-C does (a SIGINT to the main thread, which a section
    blocked in a wait answers at once); `pressed` tells the two apart. Off a terminal,
    nothing."""

    POLL_S = 0.1

    def __init__(self):
        from driver.input import QuitKey

        self.keys = QuitKey()
        self.pressed = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.keys.close()

    @contextlib.contextmanager
    def watching(self) -> Iterator[None]:
        if not self.keys.active:
            yield
            return
        done = threading.Event()
        main = threading.main_thread().ident

        def watch():
            while not done.wait(self.POLL_S):
                if self.keys.pressed():
                    self.pressed = True
                    signal.pthread_kill(main, signal.SIGINT)
                    return

        thread = threading.Thread(target=watch, name="bench q", daemon=True)
        thread.start()
        try:
            yield
        finally:
            done.set()
            thread.join()
