"""The one wrapper every ``blockrl-<tool>`` console entry point runs under::

    from blockrl.utils.cli import hydra_main
    main = hydra_main("train", "blockrl.cli.train:run")   # or a function: hydra_main("report", run)

``main()`` composes ``blockrl/conf/<config_name>.yaml`` with Hydra from the command line, as ``@hydra.main`` does
(``--help``, ``--cfg job``, ``--multirun`` and sweeps included), and before any work:

- checks every value with :func:`blockrl.config.validate`;
- checks the output folder with :func:`blockrl.utils.io.guard_out` (a run there needs ``resume=true`` or
  ``overwrite=true``; stale temporary files are removed);
- keeps library start-up chatter (absl, torchrl, matplotlib INFO lines) off the console: Hydra's console handler
  shows warnings only, on stderr (``common.yaml``), the job's ``<tool>.log`` keeps everything, and torchrl's own
  handler is set to warnings on stderr.

A user error (:class:`blockrl.utils.errors.UserError`, Hydra's composition errors: a missing ``out=``, an unknown
key, a bad group option) prints one line ``blockrl-<tool>: error: <message>`` on stderr and exits with code 2; with
``HYDRA_FULL_ERROR=1`` or ``debug=true`` its traceback shows instead. Any other exception is a bug and keeps its
traceback. A run that fails before writing anything leaves no folder behind. Giving ``fn`` as ``"module:function"``
imports the tool's code only once the command line is accepted, so ``--help`` and bad input answer fast.
"""
from __future__ import annotations

import contextlib
import difflib
import importlib
import logging
import os
import re
import shutil
import sys
from pathlib import Path
from typing import Any, Callable

from blockrl.utils.errors import UserError, is_user_error, one_line

CONF = Path(__file__).resolve().parents[1] / "conf"
# per tool: the file resume=true continues (None: no resume), and whether the wrapper guards ``out`` (generate
# quickstart and study resume by rerunning the same command and guard their folders themselves)
RESUME_FILE = {"train": "checkpoint.pt", "pretrain": "checkpoint.pt"}
SELF_GUARDED = ("generate", "quickstart", "study")
_HYDRA_FLAGS = ("help", "hydra_help", "cfg", "info", "shell_completion", "multirun", "experimental_rerun",
                "config_path", "config_name", "config_dir")


def hydra_main(config_name: str, fn: Callable[[Any], Any] | str, tool: str | None = None) -> Callable[..., Any]:
    """A console-script ``main()`` running ``fn(cfg)`` on the validated config; see the module docstring.

    ``main(cfg)`` with a composed config (tests, notebooks) validates it and calls ``fn`` directly, no Hydra.
    """
    tool = tool or config_name
    prog = f"blockrl-{tool}"
    preflight: dict[str, Any] = {}  # the pre-flight's findings for the job: out and the names it held before

    def task(cfg):
        with report_user_errors(prog, _debug(cfg.get("debug"))):
            _quiet_libraries()
            if preflight.get("out") is None:  # multirun, or flags the pre-flight leaves to Hydra
                from blockrl.config import validate

                validate(cfg, tool)
                preflight.update(_guard(cfg, tool, keep=_hydra_files(cfg, tool)))
            return _run_tool(_resolve(fn), cfg, tool, preflight.pop("out"), preflight.pop("before"))

    task.__module__ = f"blockrl.cli.{tool}"  # Hydra names the job (and its <tool>.log) after this module

    def main(cfg=None):
        if cfg is not None:
            from blockrl.config import validate

            validate(cfg, tool)
            return _resolve(fn)(cfg)
        os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")  # torchrl reads these when first imported
        os.environ.setdefault("TORCHRL_CONSOLE_STREAM", "stderr")
        with report_user_errors(prog, _debug("debug=true" in [a.lower() for a in sys.argv[1:]])):
            preflight.update(_preflight(config_name, tool, sys.argv[1:]))
        if not _owns_out():  # Hydra's start-up files of the other ranks go to a throwaway folder, not into out
            import tempfile

            sys.argv += [f"hydra.run.dir={tempfile.mkdtemp(prefix=f'{prog}-rank')}", "hydra.output_subdir=null"]
        import hydra

        hydra.main(config_path=str(CONF), config_name=config_name, version_base="1.3")(task)()

    main.__doc__ = f"The {prog} console command."
    main.job = fn  # what a light entry point below runs
    return main


def _debug(flag: Any) -> bool:
    return bool(flag is True or os.environ.get("HYDRA_FULL_ERROR") == "1")


@contextlib.contextmanager
def report_user_errors(prog: str, debug: bool = False):
    """Turn a user error inside the block into one stderr line and exit code 2 (unless ``debug``)."""
    try:
        yield
    except SystemExit:
        raise
    except Exception as e:  # noqa: BLE001 - sorted into user errors (one line) and bugs (re-raised)
        if debug or not is_user_error(e):
            raise
        print(f"{prog}: error: {one_line(str(e))}", file=sys.stderr)
        raise SystemExit(2) from None


def _resolve(fn: Callable[[Any], Any] | str) -> Callable[[Any], Any]:
    """``fn`` itself, or the function ``"module:name"`` names; a ``hydra_main`` command stands for its job."""
    if isinstance(fn, str):
        module, _, name = fn.partition(":")
        fn = getattr(importlib.import_module(module), name)
    while hasattr(fn, "job"):
        fn = _resolve(fn.job)
    return fn


# ----------------------------------------------------------------------------------- before Hydra runs the job
def _preflight(config_name: str, tool: str, argv: list[str]) -> dict[str, Any]:
    """Compose, validate and guard ``out`` before Hydra creates the run folder; ``{}`` when Hydra must handle the
    flags itself (``--help``, ``--multirun``, ...; the job then does these checks)."""
    from hydra._internal.utils import get_args_parser

    args = get_args_parser().parse_args(argv)
    if any(getattr(args, flag, None) for flag in _HYDRA_FLAGS):
        return {}
    cfg = compose_or_explain(config_name, list(args.overrides), prog=f"blockrl-{tool}")
    from blockrl.config import validate

    validate(cfg, tool)
    return _guard(cfg, tool)


def compose_or_explain(config_name: str, overrides: list[str], prog: str = "blockrl"):
    """The composed config (with its ``hydra`` node); a composition error becomes a :class:`UserError` whose one
    line names the override and what is allowed."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    try:
        with initialize_config_dir(config_dir=str(CONF), version_base="1.3", job_name=prog):
            return compose(config_name=config_name, overrides=overrides, return_hydra_config=True)
    except (HydraException, OmegaConfBaseException) as e:
        if _debug(None):
            raise
        raise UserError(explain_hydra_error(e, config_name, overrides)) from e


def explain_hydra_error(e: BaseException, config_name: str, overrides: list[str]) -> str:
    """One line for a Hydra composition error: the override at fault and the allowed values or keys."""
    from hydra.errors import MissingConfigException, OverrideParseException

    if isinstance(e, MissingConfigException) and getattr(e, "missing_cfg_file", None):
        group, _, option = str(e.missing_cfg_file).rpartition("/")
        options = ", ".join(e.options or []) or "none"
        return f"{group}={option}: no such option; allowed values are {options}"
    if isinstance(e, OverrideParseException):
        bad = _unparsable(overrides)
        return f"{bad or ' '.join(overrides)}: not a valid override ({str(e).splitlines()[0]}); write key=value"
    m = re.match(r"Could not override '([^']+)'", str(e))
    if m:
        key = m.group(1)
        given = next((o for o in overrides if o.split("=", 1)[0].lstrip("~+") == key), key)
        near = difflib.get_close_matches(key, _known_keys(config_name), n=1, cutoff=0.75)
        hint = f" (did you mean {near[0]}?)" if near else ""
        return f"{given}: unknown key: blockrl-{config_name} has no setting {key}{hint}"
    return one_line(str(e)).split("; Config search path")[0]


def _unparsable(overrides: list[str]) -> str | None:
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for o in overrides:
        try:
            parser.parse_override(o)
        except Exception:  # noqa: BLE001 - the first one that fails is the one to name
            return o
    return None


def _known_keys(config_name: str) -> list[str]:
    """Every dotted key of the default config (for "did you mean" hints)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import DictConfig

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name=config_name)
    keys: list[str] = []

    def walk(node, prefix):
        for k in node.keys():
            child = node._get_node(k)
            keys.append(prefix + str(k))
            if isinstance(child, DictConfig):
                walk(child, f"{prefix}{k}.")

    walk(cfg, "")
    return keys


def _guard(cfg, tool: str, keep: tuple[str, ...] = ()) -> dict[str, Any]:
    """Apply :func:`blockrl.utils.io.guard_out` to ``cfg.out`` with the tool's resume/overwrite settings."""
    from blockrl.utils.io import _out_path, guard_out, remove_stale_tmp

    out = cfg.get("out")
    if not _owns_out():  # rank 0 guards it (another rank would find rank 0's marker there and refuse the start)
        return {"out": _out_path(out), "before": None}
    if tool in SELF_GUARDED:
        path = _out_path(out)
        if path.is_dir():
            remove_stale_tmp(path)
        return {"out": path, "before": _names(path)}
    resume, overwrite = bool(cfg.get("resume", False)), bool(cfg.get("overwrite", False))
    path, _ = guard_out(out, tool, resume=resume, overwrite=overwrite, resume_file=RESUME_FILE.get(tool), keep=keep)
    return {"out": path, "before": _names(path)}


def _owns_out() -> bool:
    """Whether this process owns ``out``: always, except under torchrun, where rank 0 alone guards, marks and
    writes the folder, and the other ranks leave no file in it (each rank checking a folder its siblings are
    starting in refuses the later ones)."""
    return os.environ.get("RANK", "0") == "0"


def _names(path: Path) -> frozenset | None:
    """The names in folder ``path`` now; ``None`` when it does not exist."""
    return frozenset(p.name for p in path.iterdir()) if path.is_dir() else None


def _hydra_files(cfg, tool: str) -> tuple[str, ...]:
    """The names Hydra wrote into ``out`` for this job (when ``out`` is the job's folder), else ``()``."""
    from hydra.core.hydra_config import HydraConfig

    try:
        job_dir = Path(HydraConfig.get().runtime.output_dir).resolve()
    except ValueError:
        return ()
    if job_dir != Path(str(cfg.get("out"))).expanduser().resolve():
        return ()
    return (".hydra", f"{tool}.log")


# ----------------------------------------------------------------------------------- the job
def _quiet_libraries() -> None:
    """torchrl's INFO lines (its own coloured stdout handler) down to warnings, on stderr."""
    if "torchrl" in sys.modules:
        log = logging.getLogger("torchrl")
        log.setLevel(max(log.level, logging.WARNING))
        for h in log.handlers:
            if isinstance(h, logging.StreamHandler) and h.stream is sys.stdout:
                h.setStream(sys.stderr)


STARTUP_FILES = (".hydra", "wandb")  # written at start-up, before the tool has produced anything


def _run_tool(fn: Callable[[Any], Any], cfg, tool: str, path: Path, before: frozenset | None) -> Any:
    """Mark ``path`` as a run of ``tool`` and run ``fn``; if it fails having written nothing but start-up files,
    undo the start: remove the folder it created, or the start-up files it added to an existing folder.
    ``before``: the names the folder held before this command (``None``: it did not exist)."""
    from blockrl.utils.io import write_marker

    if not _owns_out():
        return fn(cfg)
    path.mkdir(parents=True, exist_ok=True)
    if tool not in SELF_GUARDED:
        write_marker(path, tool)
    try:
        return fn(cfg)
    except BaseException:
        _undo_start(path, tool, before)
        raise


def _undo_start(path: Path, tool: str, before: frozenset | None) -> None:
    from blockrl.utils.io import MARKER

    if not path.is_dir():
        return
    new = {p.name for p in path.iterdir()} - (before or frozenset())
    if not new <= {*STARTUP_FILES, f"{tool}.log", MARKER}:
        return  # the tool wrote something: keep it all
    if before is None:
        shutil.rmtree(path, ignore_errors=True)
        return
    for name in new:
        p = path / name
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


# Light console entry points: each imports its tool's module only once the command line is accepted, so
# ``--help`` and refused input answer without importing torch (pyproject: blockrl-train = "blockrl.utils.cli:train").
# Each needs blockrl/cli/<tool>.py to define ``main = hydra_main("<tool>", <its job function>)``.
train = hydra_main("train", "blockrl.cli.train:main")
eval = hydra_main("eval", "blockrl.cli.eval:main")  # noqa: A001 - the command's name
pretrain = hydra_main("pretrain", "blockrl.cli.pretrain:main")
analyze = hydra_main("analyze", "blockrl.cli.analyze:main")
generate = hydra_main("generate", "blockrl.cli.generate:main")
render = hydra_main("render", "blockrl.cli.render:main")
report = hydra_main("report", "blockrl.cli.report:main")
quickstart = hydra_main("quickstart", "blockrl.cli.quickstart:main")
study = hydra_main("study", "blockrl.cli.study:main")
COMMANDS = {"train": train, "eval": eval, "pretrain": pretrain, "analyze": analyze, "generate": generate,
            "render": render, "report": report, "quickstart": quickstart, "study": study}

if __name__ == "__main__":  # python -m blockrl.utils.cli <tool> key=value ...
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        raise SystemExit(f"usage: python -m blockrl.utils.cli {{{','.join(COMMANDS)}}} key=value ...")
    command = COMMANDS[sys.argv.pop(1)]
    command()
