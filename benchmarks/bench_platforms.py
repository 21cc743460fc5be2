"""What the FMU's extra platforms cost: build time, run time under Wine and qemu-user, size.

    python -m benchmarks.bench_platforms [--repeats N] [--out benchmarks/platforms_results.json]

1. Build: both FMUs from scratch into a fresh folder (CMake configure, compile, package), with the
   host's binary only and with every platform whose toolchain is present. Interleaved; median.
2. Run: the trajectory driver of the test suite (tests/c/fmu_trajectory.c: FMI 2 and FMI 3, CS and
   ME, 13,000 steps of 1 ms each, i.e. 52,000 steps per run) on the binaries of the multi-platform
   FMUs, natively, under qemu-user and under Wine (one persistent wineserver, the prefix booted
   beforehand; that boot is timed once, with a new prefix). Wall time of the process,
   interleaved; median.
3. The size of each FMU and of each binary in it (stored and deflated).

Writes the JSON and a markdown table beside it (`.md`). Needs the cross toolchains, Wine and
qemu-user for their rows (a missing one is reported, not timed).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description

from heli3dof.fmu.build import build_fmus
from heli3dof.fmu.platforms import PLATFORMS, Platform, host, select
from tests.platform_tools import Wine, build_driver, qemu_aarch64, run_to_files

from .bench_batch import machine_info

HERE = Path(__file__).resolve().parent
STEPS_PER_RUN = 4 * 13_000


def timed(call: Callable[..., Any], *args: Any, **kwargs: Any) -> float:
    start = time.perf_counter()
    call(*args, **kwargs)
    return time.perf_counter() - start


def sizes(fmus: dict[int, Path]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for version, fmu in fmus.items():
        with zipfile.ZipFile(fmu) as z:
            binaries = {i.filename: {"bytes": i.file_size, "deflated": i.compress_size}
                        for i in z.infolist() if i.filename.startswith("binaries/") and not i.is_dir()}
            rest = sum(i.compress_size for i in z.infolist() if not i.filename.startswith("binaries/"))
        out[f"fmi{version}"] = {"file": fmu.name, "bytes": fmu.stat().st_size, "binaries": binaries,
                                "everything_else_deflated": rest}
    return out


def runners(work: Path, fmus: dict[int, Path],
            skipped: dict[str, str]) -> tuple[dict[str, list[str]], Wine | None]:
    """The command that runs the driver on each platform's binaries (and the Wine it needs)."""
    folders = {v: work / f"fmi{v}" for v in fmus}
    for v, fmu in fmus.items():
        extract(str(fmu), str(folders[v]))
    tokens = {v: read_model_description(str(folders[v])).guid for v in fmus}

    def arguments(p: Platform, convert: Callable[[Path], str] = str) -> list[str]:
        libraries = {v: folders[v] / "binaries" / p.folder(v) / p.library("Heli3DoF") for v in (2, 3)}
        return [a for v in (2, 3) for a in (convert(libraries[v]), tokens[v])]

    commands: dict[str, list[str]] = {}
    wine = None
    for p in PLATFORMS.values():
        if p.name in skipped:
            continue
        exe = str(build_driver(p, work, folders[2] / "sources"))
        try:
            if p.native:
                commands[p.name] = [exe, *arguments(p)]
            elif p.extension == ".dll":
                wine = Wine(work / "wine")
                commands[p.name] = [wine.wine, exe, *arguments(p, Wine.path)]
            else:
                assert p.sysroot is not None
                commands[p.name] = [qemu_aarch64(), "-L", p.sysroot, exe, *arguments(p)]
        except LookupError as exc:
            skipped[p.name] = str(exc)
    return commands, wine


def markdown(r: dict[str, Any]) -> str:
    m, b, run = r["machine"], r["build_seconds"], r["run_seconds"]
    lines = [f"# Platforms: build, run, size ({m['date']}, commit {m['git_commit']})", "",
             f"Machine: {m['cpu_model']}, {m['cpus_usable']} usable CPUs, load {m['load_average'][0]:.1f} "
             f"at start; median of {r['repeats']}, interleaved.", "",
             "| build (both FMUs, from scratch) | s |", "| --- | ---: |",
             f"| host only ({r['host']}) | {b['host_only']:.1f} |",
             f"| {', '.join(r['built'])} | {b['all']:.1f} |", "",
             f"| run of the trajectory driver ({STEPS_PER_RUN:,} steps) | s | µs per step | vs native |",
             "| --- | ---: | ---: | ---: |"]
    for name, seconds in run.items():
        lines.append(f"| {name} | {seconds:.2f} | {1e6 * seconds / STEPS_PER_RUN:.2f} | "
                     f"{seconds / run[r['host']]:.1f}x |")
    if r["wineboot_seconds"] is not None:
        lines += ["", f"Booting a new Wine prefix (once per prefix): {r['wineboot_seconds']:.1f} s."]
    for name, reason in r["skipped"].items():
        lines.append(f"\nNot measured: {name}: {reason}")
    lines += ["", "| FMU | bytes | binary | bytes | deflated |", "| --- | ---: | --- | ---: | ---: |"]
    for s in r["sizes"].values():
        for i, (binary, size) in enumerate(s["binaries"].items()):
            lead = f"| {s['file']} | {s['bytes']:,}" if i == 0 else "| |"
            lines.append(f"{lead} | `{binary}` | {size['bytes']:,} | {size['deflated']:,} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(HERE / "platforms_results.json"))
    args = parser.parse_args(argv)
    machine = machine_info()
    everything, skipped = select(None)
    builds: dict[str, list[float]] = {"host_only": [], "all": []}
    runs: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-platforms-") as tmp:
        work = Path(tmp)
        for i in range(args.repeats):
            builds["host_only"].append(timed(build_fmus, work / f"host-{i}", platforms=[host()]))
            builds["all"].append(timed(build_fmus, work / f"all-{i}", platforms=everything))
        fmus = build_fmus(work / "fmu", platforms=everything)
        commands, wine = runners(work, fmus, skipped)
        boot = None
        if wine is not None:
            boot = timed(wine.start)
        try:
            for i in range(args.repeats):
                for name, command in commands.items():
                    env = wine.env if wine is not None and command[0] == wine.wine else None
                    start = time.perf_counter()
                    code, _, err = run_to_files(command, work / f"run-{name}-{i}", env)
                    runs.setdefault(name, []).append(time.perf_counter() - start)
                    if code != 0:
                        raise SystemExit(f"{name}: the driver failed ({code}):\n{err[-2000:]}")
        finally:
            if wine is not None:
                wine.stop()
        results = {"machine": machine, "repeats": args.repeats, "host": host().name,
                   "built": [p.name for p in everything], "skipped": skipped,
                   "build_seconds": {k: statistics.median(v) for k, v in builds.items()},
                   "build_samples": builds, "wineboot_seconds": boot,
                   "run_seconds": {k: statistics.median(v) for k, v in runs.items()}, "run_samples": runs,
                   "sizes": sizes(fmus)}
    out = Path(args.out)
    out.write_text(json.dumps(results, indent=2) + "\n")
    out.with_suffix(".md").write_text(markdown(results))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
