"""The ``vln`` command. ``vln run`` is a plain Hydra app (every override, ``-m``, ``--cfg``,
``hydra/launcher=...`` behave as in any Hydra app); the other commands are small argparse tools.

Nothing here imports torch or transformers at start-up: ``vln --help`` and ``vln plugins`` stay
fast, and plugin modules import heavy libraries inside their factories.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vln.errors import UserError

log = logging.getLogger("vln")
CONFIG_MODULE = "vln.conf"
USAGE = """usage: vln <command> [args]

commands:
  run [OVERRIDES]               train and evaluate (a Hydra app: -m, --cfg job, hydra/launcher=...)
  eval checkpoint=PATH [OVR]    evaluate a saved checkpoint with its run's config (+ overrides)
  plugins [--json]              list installed components: name, kind, distribution, version
  table DIR... [options]        aggregate run / sweep dirs into an ablation table
  plot RUN_DIR                  draw training and auxiliary-loss curves as PNG
  data generate [OVERRIDES]     build the selected env's data set (e.g. the embedded benchmark)

Set VLN_DEBUG=1 to see tracebacks. `vln <command> --help` for details.
"""


def _debug() -> bool:
    return os.environ.get("VLN_DEBUG", "") not in {"", "0"}


def _fail(message: str) -> None:
    print(f"vln: error: {message}", file=sys.stderr)
    raise SystemExit(2)


# --------------------------------------------------------------------------- run / eval

def _task(cfg: Any) -> Any:
    """The Hydra task function, run once per job (in launcher workers too)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    from vln import experiment, plugin_manager, preemption

    plugin_manager.load()  # idempotent; launcher workers start with an empty registry
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    info = {"overrides": list(hc.overrides.task), "override_dirname": hc.job.override_dirname,
            "sweep_dir": hc.sweep.dir if multirun else None, "job_num": hc.job.num if multirun else None,
            "experiment": hc.runtime.choices.get("experiment")}
    try:
        return experiment.run(cfg, Path(hc.runtime.output_dir), info)
    except preemption.Preempted as exc:  # checkpoint saved, results.json says "preempted"
        log.warning("%s; continue with resume=true hydra.run.dir=%s", exc, hc.runtime.output_dir)
        preemption.hand_over()  # inside a submitit job: its handler requeues the job and exits
        return {"status": "preempted"}
    except Exception as exc:
        if _debug():
            raise
        if multirun:  # one failing job is recorded in its run dir and does not stop the others
            log.error("job %s failed: %s: %s", hc.job.num, type(exc).__name__, exc)
            return {"status": "failed"}
        if isinstance(exc, UserError):
            _fail(str(exc))
        log.exception("run failed")
        _fail(f"{type(exc).__name__}: {exc} (traceback in {hc.runtime.output_dir}/results.json)")


def _validate(overrides: list[str]) -> Any:
    """Compose once before Hydra does, to turn composition errors into one line and exit code 2.

    Sweep overrides are checked on their first value (a glob is left to Hydra). Returns the
    composed config (with ``hydra``), or None if its run dir cannot be resolved before Hydra runs.
    """
    from hydra import compose, initialize_config_module
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import ValueType
    from hydra.errors import HydraException, MissingConfigException, OverrideParseException
    from omegaconf.errors import OmegaConfBaseException

    plain = [o for o in overrides if not o.startswith("-")]
    try:
        parsed = OverridesParser.create().parse_overrides(plain)
    except OverrideParseException as exc:
        _fail(f"bad override: {str(exc).splitlines()[0]}")
    checked = []
    for override in parsed:
        if override.value_type == ValueType.GLOB_CHOICE_SWEEP:
            continue
        if override.is_sweep_override():
            first = next(iter(override.sweep_string_iterator()), None)
            if first is None:
                continue
            checked.append(f"{override.get_key_element()}={first}")
        else:
            checked.append(override.input_line)
    try:
        with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
            composed = compose("config", overrides=checked, return_hydra_config=True)
    except MissingConfigException as exc:
        group = (exc.missing_cfg_file or "").split("/")[0]
        options = ", ".join(exc.options or [])
        name = (exc.missing_cfg_file or "").split("/", 1)[-1]
        if options:
            _fail(f"unknown {group} '{name}'; available: {options}")
        _fail(str(exc).splitlines()[0])
    except (HydraException, OmegaConfBaseException, ValueError) as exc:
        _fail(" ".join(str(exc).split()))
    try:
        out = Path(str(composed.hydra.run.dir))
    except OmegaConfBaseException:
        return None
    existing = next(p for p in [out, *out.parents] if p.exists())
    try:  # a real write: os.access says yes to root even where nothing can be created (/proc)
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        _fail(f"output dir {out} is not writable ({existing}: {exc.strerror})")
    return composed


def _expand_nested_globs(argv: list[str]) -> list[str]:
    """Hydra's ``glob()`` sees a group's own options only, so ``experiment=glob(thesis/*)`` would
    match nothing in ``conf/experiment/thesis/``: expand globs naming a subfolder here, into the
    plain choice sweep Hydra understands. Globs without a ``/`` are left to Hydra."""
    from hydra import initialize_config_module
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.object_type import ObjectType
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.override_parser.types import ValueType
    from hydra.errors import OverrideParseException

    out = list(argv)
    if not any("glob(" in a for a in argv):
        return out
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        loader = GlobalHydra.instance().config_loader()

        def options(group: str, prefix: str = "") -> list[str]:
            names = [prefix + o for o in loader.get_group_options(group, ObjectType.CONFIG)]
            for sub in loader.get_group_options(group, ObjectType.GROUP):
                names += options(f"{group}/{sub}", f"{prefix}{sub}/")
            return names

        for i, arg in enumerate(argv):
            if arg.startswith("-") or "glob(" not in arg:
                continue
            try:
                override = OverridesParser.create().parse_overrides([arg])[0]
            except OverrideParseException:
                continue  # _validate reports it
            glob = override.value()
            if override.value_type != ValueType.GLOB_CHOICE_SWEEP or not any("/" in p for p in glob.include):
                continue
            group = override.key_or_group
            matched = glob.filter(options(group))
            if not matched:
                _fail(f"{arg}: matches no option of group '{group}'")
            out[i] = f"{override.get_key_element()}={','.join(matched)}"
    return out


def _hydra(argv: list[str], prog: str) -> None:
    import hydra

    from vln import distributed, plugin_manager

    plugin_manager.load()
    argv = _expand_nested_globs(argv)
    if not any(a in {"--help", "-h", "--hydra-help", "--info", "--version"} or a.startswith("--cfg")
               or a in {"-c"} for a in argv):
        composed = _validate(argv)
        argv = [*argv, *distributed.output_dir_overrides(composed)]  # torchrun: rank 0's run dir
    main = hydra.main(version_base="1.3", config_path=f"pkg://{CONFIG_MODULE}", config_name="config")(_task)
    sys.argv = [prog, *argv]
    main()
    _exit_if_sweep_failed(argv)


def _exit_if_sweep_failed(argv: list[str]) -> None:
    """Hydra returns normally after a sweep; make a sweep with a failed job exit non-zero."""
    if not any(a in {"-m", "--multirun"} for a in argv):
        return
    from vln import sweep

    failed = sweep.last_failures()
    if failed:
        _fail(f"{failed} job(s) of the sweep failed; see summary.json in the sweep dir")


def _eval(argv: list[str]) -> None:
    """Re-run a checkpoint's own composition (its saved overrides) with training switched off."""
    import yaml

    given = {a.split("=", 1)[0].lstrip("+~"): a for a in argv if "=" in a and not a.startswith("-")}
    if "checkpoint" not in given:
        _fail("vln eval needs checkpoint=PATH (a checkpoint dir such as RUN_DIR/checkpoints/final)")
    checkpoint = Path(given["checkpoint"].split("=", 1)[1]).expanduser().resolve()
    if not checkpoint.exists():
        _fail(f"checkpoint not found: {checkpoint}")
    run_dir = checkpoint.parent.parent
    saved: list[str] = []
    overrides_file = run_dir / ".hydra" / "overrides.yaml"
    if overrides_file.is_file():
        saved = list(yaml.safe_load(overrides_file.read_text()) or [])
    keep = [o for o in saved if o.split("=", 1)[0].lstrip("+~") not in given | {"train": 1, "resume": 1}]
    rest = [a for a in argv if not a.startswith("checkpoint=")]
    _hydra([*keep, *rest, f"checkpoint={checkpoint}", "train=false"], "vln eval")


# --------------------------------------------------------------------------- plugins

def _plugins(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(prog="vln plugins", description="List installed components.")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    args = parser.parse_args(argv)
    from vln import plugin_manager
    from vln.registry import KINDS

    rows = [{"name": c.name, "kind": c.group, "distribution": c.distribution, "version": c.version}
            for c in plugin_manager.load()]
    rows.sort(key=lambda r: (list(KINDS.values()).index(r["kind"]), r["name"]))
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    columns = ("kind", "name", "distribution", "version")
    widths = {k: max(len(k), *(len(r[k]) for r in rows)) for k in columns}
    for r in [{k: k for k in columns}, *rows]:
        print("  ".join(f"{r[k]:<{widths[k]}}" for k in columns).rstrip())


# --------------------------------------------------------------------------- data

def _data(argv: list[str]) -> None:
    if not argv or argv[0] != "generate":
        _fail("usage: vln data generate [OVERRIDES]  (e.g. env=rooms env.train_episodes=2000)")
    overrides = argv[1:]
    from hydra import compose, initialize_config_module

    from vln import plugin_manager

    registry = plugin_manager.load()
    _validate(overrides)
    with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    benchmark = registry.get("envs", cfg.env.name).build(
        cfg.env, seed=int(cfg.seed), data_dir=Path(cfg.data_dir).expanduser(),
        cache_dir=Path(cfg.cache_dir).expanduser())
    location = getattr(benchmark, "root", None)
    counts = {s: len(benchmark.episodes(s)) for s in (benchmark.train_split, *benchmark.eval_splits)}
    print(f"{cfg.env.name}: " + ", ".join(f"{s} {n} episodes" for s, n in counts.items())
          + (f" in {location}" if location else ""))


# --------------------------------------------------------------------------- entry point

def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s] %(message)s")
    if not argv or argv[0] in {"-h", "--help", "help"}:
        print(USAGE, end="")
        return
    command, rest = argv[0], argv[1:]
    try:
        if command == "run":
            _hydra(rest, "vln run")
        elif command == "eval":
            _eval(rest)
        elif command == "plugins":
            _plugins(rest)
        elif command == "table":
            from vln import table

            table.main(rest)
        elif command == "plot":
            from vln import plot

            plot.main(rest)
        elif command == "data":
            _data(rest)
        else:
            _fail(f"unknown command '{command}'; commands: run, eval, plugins, table, plot, data")
    except UserError as exc:
        if _debug():
            raise
        _fail(str(exc))


if __name__ == "__main__":
    main()
