"""The private TorchRL names blockrl relies on (``blockrl.rl.loss.PRIVATE_TORCHRL``) against the installed TorchRL.

TorchRL has no public equivalent for them and may rename or drop any of them in a release, so a TorchRL upgrade
must fail here, naming what to re-check, rather than silently change training. Three guards: the installed
version is the one ``pyproject.toml`` pins; every listed attribute exists and still behaves as blockrl uses it;
and a scan of ``blockrl/rl/*.py`` and ``blockrl/replay/*.py`` finds no other private TorchRL name.
"""
from __future__ import annotations

import ast
import importlib.metadata
import inspect
import re
import tomllib
from pathlib import Path

import pytest
import torch
import torchrl

from blockrl.rl.loss import PRIVATE_TORCHRL, ForeachSoftUpdate
from test_train import _batch, _loss

ROOT = Path(__file__).resolve().parents[1]
BLOCKRL = ROOT / "blockrl"
SCANNED = sorted([*(BLOCKRL / "rl").glob("*.py"), *(BLOCKRL / "replay").glob("*.py")])
TORCHRL = Path(torchrl.__file__).resolve().parent
UPGRADE = ("on a TorchRL upgrade, re-check every PRIVATE_TORCHRL entry of blockrl/rl/loss.py against the new "
           "TorchRL source (TD3Loss and SoftUpdate in torchrl/objectives), fix their users in blockrl/rl, then "
           "move the torchrl pin in pyproject.toml")


def pinned(package: str) -> str:
    """The ``package==X`` version ``pyproject.toml``'s dependencies pin."""
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    found = [d.split("==", 1)[1].strip() for d in deps if re.fullmatch(rf"{package}\s*==\s*\S+", d.strip())]
    assert len(found) == 1, f"pyproject.toml should pin {package} exactly once (=={package} X), has {deps}"
    return found[0]


def test_installed_torchrl_is_the_pinned_version():
    pin = pinned("torchrl")
    for installed in (torchrl.__version__, importlib.metadata.version("torchrl")):
        assert installed == pin, f"torchrl {installed} is installed but pyproject.toml pins {pin}: {UPGRADE}"


@pytest.fixture(scope="module")
def built():
    """A tiny TD3HERLoss and ForeachSoftUpdate, for the attributes TorchRL sets on instances only."""
    loss, _ = _loss()
    return {"TD3Loss": loss, "SoftUpdate": ForeachSoftUpdate(loss, tau=0.05)}


@pytest.mark.parametrize("cls, name", sorted(PRIVATE_TORCHRL, key=lambda k: (k[0].__name__, k[1])),
                         ids=lambda v: v if isinstance(v, str) else v.__name__)
def test_each_listed_private_attribute_exists_on_its_class(built, cls, name):
    assert cls.__module__.startswith("torchrl."), f"PRIVATE_TORCHRL lists {cls}, which is not a TorchRL class"
    instance = built[cls.__name__]
    assert isinstance(instance, cls)
    found = inspect.getattr_static(cls, name, None) is not None or name in vars(instance)
    assert found, (f"torchrl {torchrl.__version__}: {cls.__name__}.{name} no longer exists (blockrl uses it for "
                   f"{PRIVATE_TORCHRL[(cls, name)]}); {UPGRADE}")


def test_the_private_attributes_still_mean_what_blockrl_reads_them_as(built):
    """What blockrl/rl/loss.py assumes of each one, beyond its existence."""
    loss, soft = built["TD3Loss"], built["SoftUpdate"]
    why = f"torchrl {torchrl.__version__} changed %s; {UPGRADE}"
    cached = loss._cached_detach_qvalue_network_params
    assert set(cached[0].keys(True, True)) == set(loss.qvalue_network_params[0].keys(True, True)), \
        why % "TD3Loss._cached_detach_qvalue_network_params (no longer the critics' parameters, first critic at [0])"
    assert not any(p.requires_grad for p in cached[0].values(True, True)), \
        why % "TD3Loss._cached_detach_qvalue_network_params (its parameters are no longer detached)"
    x = torch.arange(4.0)
    reduced = loss._reduce_loss(x, tensordict=_batch(4), weights=None)
    assert reduced.shape == () and reduced.item() == pytest.approx(1.5), \
        why % "TD3Loss._reduce_loss(loss, tensordict=..., weights=None) (no longer the configured mean reduction)"
    assert sorted(soft._target_names) == ["target_actor_network_params", "target_qvalue_network_params"], \
        why % "SoftUpdate._target_names (no longer the loss's target parameter attribute names)"
    sources = {k if isinstance(k, tuple) else (k,) for k in soft._sources.keys(True, True)}
    targets = {k if isinstance(k, tuple) else (k,) for k in soft._targets.keys(True, True)}
    assert {("target_" + k[0], *k[1:]) for k in sources} == targets, \
        why % "SoftUpdate._sources/_targets (a source key with 'target_' before its first part names its target)"


# ------------------------------------------------------------------------------------------------ the source scan
def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_uses(source: str) -> tuple[dict[str, int], dict[str, int]]:
    """``({name: first line} of every private ``._name`` attribute, {name: first line} of every private name
    imported from a ``torchrl`` module or on its module path)`` in ``source``."""
    attributes: dict[str, int] = {}
    imported: dict[str, int] = {}
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            attributes.setdefault(node.attr, node.lineno)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "torchrl":
            for name in [*node.module.split("."), *(a.name for a in node.names)]:
                if _private(name):
                    imported.setdefault(name, node.lineno)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                for name in parts if parts[0] == "torchrl" else ():
                    if _private(name):
                        imported.setdefault(name, node.lineno)
    return attributes, imported


def defined_names(source: str) -> set[str]:
    """Private names ``source`` defines itself: functions, classes, assigned names and attributes."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            found.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            found.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            found.add(node.id)
    return {n for n in found if _private(n)}


def torchrl_defines(names) -> set[str]:
    """Those of ``names`` that TorchRL's installed source defines: ``def``/``class`` of that name, or an
    assignment to it or to an attribute of that name (read as text, which is faster than parsing TorchRL)."""
    names = set(names)
    if not names:
        return set()
    alt = "|".join(map(re.escape, sorted(names)))
    assigned = r"\s*(?::[^=\n]*)?=(?!=)"  # "= ..." or ": Type = ...", not "=="
    pattern = re.compile(rf"\b(?:def|class)\s+({alt})\b|\.({alt}){assigned}|^\s*({alt}){assigned}", re.M)
    found: set[str] = set()
    for path in TORCHRL.rglob("*.py"):
        found.update(n for match in pattern.findall(path.read_text(encoding="utf-8", errors="replace"))
                     for n in match if n)
        if found == names:
            break
    return found


def blockrl_own_names() -> set[str]:
    return set().union(*(defined_names(p.read_text()) for p in BLOCKRL.rglob("*.py")))


def torchrl_overrides(path: Path) -> set[str]:
    """Private names a class in ``path`` defines that a TorchRL base class of it already has (a blockrl subclass
    overriding or shadowing TorchRL's private protocol)."""
    import importlib

    parts = path.relative_to(ROOT).with_suffix("").parts
    module = importlib.import_module(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    classes = [c for c in vars(module).values() if inspect.isclass(c) and c.__module__ == module.__name__]
    return set().union(set(), *map(shadowed_torchrl_names, classes))


def shadowed_torchrl_names(cls: type) -> set[str]:
    """Private names ``cls``'s own source defines that a TorchRL class among its bases has."""
    bases = [b for b in cls.__mro__[1:] if b.__module__.split(".")[0] == "torchrl"]
    own = defined_names(inspect.getsource(cls))  # its source, not vars(): metaclasses add names of their own
    return {n for n in own if any(inspect.getattr_static(b, n, None) is not None for b in bases)}


def unlisted_torchrl_names(sources: dict[str, str], own: set[str]) -> dict[str, str]:
    """``{name: "file:line"}`` of the private TorchRL names in ``sources`` that ``PRIVATE_TORCHRL`` does not list:
    a ``._name`` that blockrl does not define itself (``own``) but TorchRL does, and any private name imported
    from a ``torchrl`` module."""
    listed = {name for _, name in PRIVATE_TORCHRL}
    attributes, imported = {}, {}
    for label, text in sources.items():
        attrs, imps = private_uses(text)
        attributes.update({n: f"{label}:{line}" for n, line in attrs.items() if n not in attributes})
        imported.update({n: f"{label}:{line}" for n, line in imps.items() if n not in imported})
    candidates = {n for n in attributes if n not in own and n not in listed}
    found = {n: attributes[n] for n in torchrl_defines(candidates)}
    found.update({n: where for n, where in imported.items() if n not in listed})
    return found


def test_no_private_torchrl_name_beyond_the_listed_ones_in_blockrl_rl_or_replay():
    sources = {str(p.relative_to(ROOT)): p.read_text() for p in SCANNED}
    unlisted = unlisted_torchrl_names(sources, blockrl_own_names())
    overrides = set().union(*(torchrl_overrides(p) for p in SCANNED)) - {n for _, n in PRIVATE_TORCHRL}
    assert not unlisted and not overrides, (
        f"private TorchRL names not in PRIVATE_TORCHRL (blockrl/rl/loss.py): {unlisted or ''} "
        f"{sorted(overrides) or ''}; use public TorchRL API, or list them there with the reason")


def test_every_listed_name_is_still_used():
    """A stale entry would make the list claim a dependence that no longer exists."""
    used = set().union(*(private_uses(p.read_text())[0] for p in SCANNED))
    stale = {f"{cls.__name__}.{name}" for cls, name in PRIVATE_TORCHRL if name not in used}
    assert not stale, f"PRIVATE_TORCHRL lists {sorted(stale)}, which blockrl/rl and blockrl/replay no longer use"


def test_the_scan_catches_unlisted_names_and_leaves_blockrl_s_own_alone():
    own = blockrl_own_names()
    assert {"_detached_q", "_pending", "_bc_loss"} <= own  # blockrl's own private names are not TorchRL's
    source = ("from torchrl.objectives.utils import _reduce\n"
              "def f(buffer, loss, sampler):\n"
              "    buffer._storage.clear()\n"
              "    loss._detached_q(None)\n"
              "    return loss._sources, torch._foreach_add_, buffer._blockrl_made_up_name\n")
    found = unlisted_torchrl_names({"snippet.py": source}, own)
    assert found == {"_storage": "snippet.py:3", "_reduce": "snippet.py:1"}  # _sources is listed
    assert "_storage" not in own and torchrl_defines({"_storage", "_foreach_add_"}) == {"_storage"}
    assert shadowed_torchrl_names(_ShadowsSoftUpdate) == {"_targets"}
    assert shadowed_torchrl_names(ForeachSoftUpdate) == set()


class _ShadowsSoftUpdate(ForeachSoftUpdate):
    """A subclass that replaces one of SoftUpdate's private properties (``_targets``) and adds one of its own."""

    @property
    def _targets(self):
        return self._own_targets

    def _own_helper(self):
        self._own_targets = None
