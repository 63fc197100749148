"""One place for the shipped values: every literal copy of the D3QL UAV entry in the docs agrees
with ``zoo_configs/d3ql.yml``'s ``UAVDataCollection-v0`` entry.

What is a copy (:func:`copies` and :func:`prose_copies`):

- in README.md's ```python blocks: every ``D3QL(...)`` call; in ``docs/*.md``: every
  ``D3QL(...)`` call on a decision-level env (a ``"UAVDataCollectionDecisions-v0"`` argument, a
  ``DecisionWrapper``/``make_decision_env``/``gym.make("UAVDataCollectionDecisions-v0")`` call,
  or a name bound to one in the block), since the shipped entry learns decisions and the
  per-slot examples show the API with other values. Its keyword arguments with literal values
  are compared (``policy_kwargs=dict(net_arch=...)`` gives ``net_arch``); a non-literal value
  (``source.policy_kwargs``) is not. In a block that builds a ``TransferCallback`` the call is
  D3QL-TL, the entry with ``runners.TL_OVERRIDES`` (what ``sb3-d3ql transfer`` trains);
- in the same blocks: the keyword arguments of ``DecisionWrapper``, ``make_decision_env`` and
  ``gym.make`` (the decision id's, and those of the per-slot env a ``DecisionWrapper`` wraps);
- in a block with a D3QL copy that is not a transfer: ``StopTrainingOnSlotBudget(N)``
  (``max_slots``) and ``.learn(N)`` (``n_timesteps``); a transfer's budget is the target's;
- in the text of README.md and ``docs/*.md`` (code comments included): the phrases of
  :data:`PROSE`, e.g. "reward offset 0.4086" or "15-m decisions". Prose may round: "0.41"
  agrees with 0.4086.
"""

from __future__ import annotations

import ast
import inspect
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import yaml

import envs
from envs.wrappers import make_decision_env
from sb3_d3ql.experiments.runners import TL_OVERRIDES

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
ZOO_FILE = ROOT / "zoo_configs" / "d3ql.yml"
ZOO_ENV = "UAVDataCollection-v0"

#: The values every copy is checked for (the issue's list, then what the copies also state).
KEYS = (
    "learning_rate",
    "gamma",
    "batch_size",
    "buffer_size",
    "learning_starts",
    "exploration_fraction",
    "exploration_final_eps",
    "target_update_interval",
    "train_freq",
    "gradient_steps",
    "net_arch",
    "reward_offset",
    "segment",
    "max_slots",
    "n_timesteps",
    "prioritized_replay",
    "semi_mdp",
    "dueling_aggregation",
    "random_start",
    "max_episode_steps",
    "reward_centering",
    "centering_step_size",
    "rate_horizon",
    "per_slot",
    "slot_progress",
    "features_extractor_class",
    "n_centers",
    "snapshot_every",
    "snapshot_slots",
    "zone_ends",
)

#: Prose phrases -> the key whose value they state (group 1: the number).
PROSE: tuple[tuple[str, str], ...] = (
    (r"reward\s+offset\s+(?:of\s+)?(\d+(?:\.\d+)?)", "reward_offset"),
    (r"\b(\d+)[-\s]m\s+(?:segment\s+)?decisions", "segment"),
    (r"\b(\d+)-slot\s+(?:training\s+)?episodes", "max_episode_steps"),
    (r"(\d+(?:\.\d+)?)\s+gradient\s+steps\s+per\s+(?:training\s+)?slot", "per_slot"),
    (r"\b(\d+)\s+(?:Gaussian\s+)?radial\s+basis\s+functions", "n_centers"),
    (r"\bstops?\s+at\s+(\d[\d\s,_]*(?:\.\d+)?(?:e\d+)?)\s+(?:training\s+)?slots", "max_slots"),
)

DECISION_ID = envs.DECISION_ENV_ID
WRAPPER_CALLS = ("DecisionWrapper", "make_decision_env")


# ------------------------------------------------------------------ the entry
def _policy_kwargs(text: str) -> dict[str, Any]:
    """``"dict(net_arch=[128, 128], ...)"`` (the zoo's string form) as a dict."""
    call = ast.parse(text, mode="eval").body
    assert isinstance(call, ast.Call) and getattr(call.func, "id", None) == "dict", text
    values = {}
    for keyword in call.keywords:
        ok, value = _literal(keyword.value)
        assert ok, text
        values[keyword.arg] = value
    return values


def _item(items: list[Any], suffix: str) -> dict[str, Any]:
    """The keyword arguments of the ``env_wrapper``/``callback`` item named ``...suffix``."""
    for item in items:
        if isinstance(item, dict) and len(item) == 1:
            ((name, kwargs),) = item.items()
            if name.endswith(suffix):
                return dict(kwargs or {})
    raise AssertionError(f"no {suffix} in {items}")


def shipped() -> dict[str, Any]:
    """The values of :data:`KEYS` in ``zoo_configs/d3ql.yml``'s ``UAVDataCollection-v0``."""
    with open(ZOO_FILE) as f:
        entry = yaml.safe_load(f)[ZOO_ENV]
    values = {k: entry[k] for k in KEYS if k in entry}
    values["n_timesteps"] = int(entry["n_timesteps"])
    policy_kwargs = _policy_kwargs(entry["policy_kwargs"])
    values["net_arch"] = policy_kwargs["net_arch"]
    values["dueling_aggregation"] = policy_kwargs.get("dueling_aggregation", "mean")
    values["features_extractor_class"] = policy_kwargs.get("features_extractor_class")
    values["n_centers"] = policy_kwargs.get("features_extractor_kwargs", {}).get("n_centers")
    wrapper = _item(entry["env_wrapper"], ".DecisionWrapper")
    values["segment"] = wrapper["segment"]
    values["reward_offset"] = wrapper.get("reward_offset", 0.0)  # the wrapper's default
    values["zone_ends"] = wrapper.get("zone_ends", False)
    budget = _item(entry["callback"], ".StopTrainingOnSlotBudget")
    values["max_slots"] = budget["max_slots"]
    values["slot_progress"] = budget.get("progress", False)
    values["rate_horizon"] = _item(entry["callback"], ".GreedyRewardRate")["horizon"]
    values["per_slot"] = _item(entry["callback"], ".GradientStepsPerSlot")["per_slot"]
    snapshot = _item(entry["callback"], ".GreedyEvaluationSnapshot")
    values["snapshot_every"], values["snapshot_slots"] = (
        snapshot["every_slots"],
        snapshot["n_slots"],
    )
    values["random_start"] = entry["env_kwargs"]["random_start"]
    values["max_episode_steps"] = entry["env_kwargs"]["max_episode_steps"]
    return values


def test_the_entry_has_every_value():
    values = shipped()
    assert sorted(values) == sorted(KEYS)
    assert values["segment"] and values["max_slots"] and values["per_slot"]
    assert values["reward_offset"] is not None


# ------------------------------------------------------------------ the copies
@dataclass(frozen=True)
class Copy:
    """One value a doc states: where, what, and the value (``digits``: prose rounding)."""

    where: str
    key: str
    value: Any
    digits: int | None = None

    def agrees(self, expected: Any) -> bool:
        if self.digits is not None:
            return round(float(expected), self.digits) == self.value
        if isinstance(expected, float) or isinstance(self.value, float):
            return not isinstance(self.value, bool) and float(self.value) == float(expected)
        return self.value == expected


def python_blocks(path: Path) -> list[tuple[int, str]]:
    """``(first line, code)`` of each ```python block of ``path``."""
    text = path.read_text()
    return [
        (text.count("\n", 0, m.start()) + 2, m.group(1))
        for m in re.finditer(r"^```python\n(.*?)^```", text, re.M | re.S)
    ]


def _name(func: ast.expr) -> str | None:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return None


def _literal(node: ast.expr) -> tuple[bool, Any]:
    """``(True, value)`` of a literal (``dict(...)`` of literals too; a bare name, such as a
    features extractor class, as its name), else ``(False, None)``."""
    if isinstance(node, ast.Name):
        return True, node.id
    if isinstance(node, ast.Call) and _name(node.func) == "dict" and not node.args:
        items = [(k.arg, _literal(k.value)) for k in node.keywords]
        if all(ok for _, (ok, _) in items):
            return True, {k: v for k, (_, v) in items}
        return False, None
    try:
        return True, ast.literal_eval(node)
    except ValueError:
        return False, None


def _is_decision_env(node: ast.expr, bound: dict[str, ast.expr]) -> bool:
    if isinstance(node, ast.Name) and node.id in bound:
        return _is_decision_env(bound[node.id], bound)
    if isinstance(node, ast.Constant):
        return node.value == DECISION_ID
    if isinstance(node, ast.Call):
        if _name(node.func) in WRAPPER_CALLS:
            return True
        if _name(node.func) == "make" and node.args:
            return _is_decision_env(node.args[0], bound)
    return False


def _keywords(call: ast.Call, where: str) -> list[Copy]:
    found = []
    for keyword in call.keywords:
        ok, value = _literal(keyword.value)
        if not ok or keyword.arg is None:
            continue
        if keyword.arg == "policy_kwargs" and isinstance(value, dict):
            found += [Copy(where, k, v) for k, v in value.items() if k in KEYS]
            extractor = value.get("features_extractor_kwargs")
            if isinstance(extractor, dict):
                found += [Copy(where, k, v) for k, v in extractor.items() if k in KEYS]
        elif keyword.arg in KEYS:
            found.append(Copy(where, keyword.arg, value))
    return found


def _defaults(call: ast.Call, where: str) -> list[Copy]:
    """The values of :data:`KEYS` that a ``DecisionWrapper``/``make_decision_env`` call leaves
    to its defaults (a snippet that omits ``zone_ends`` builds the wrapper's default)."""
    from envs.wrappers import DecisionWrapper

    function = DecisionWrapper if _name(call.func) == "DecisionWrapper" else make_decision_env
    given = {keyword.arg for keyword in call.keywords}
    return [
        Copy(f"{where} (default)", name, p.default)
        for name, p in inspect.signature(function).parameters.items()
        if name in KEYS and name not in given and p.default not in (None, inspect.Parameter.empty)
    ]


def _first_int(call: ast.Call) -> Any:
    ok, value = _literal(call.args[0]) if call.args else (False, None)
    return value if ok and isinstance(value, int) and not isinstance(value, bool) else None


#: Callbacks of the entry -> {argument: key}; the first positional argument is the first.
CALLBACK_KEYS = {
    "GreedyRewardRate": {"horizon": "rate_horizon"},
    "GradientStepsPerSlot": {"per_slot": "per_slot"},
    "GreedyEvaluationSnapshot": {"every_slots": "snapshot_every", "n_slots": "snapshot_slots"},
    "StopTrainingOnSlotBudget": {"max_slots": None, "progress": "slot_progress"},
}


def _callback_copies(path: Path, line: int, calls: list[ast.Call]) -> list[Copy]:
    """The entry's callback arguments stated in a block with a D3QL copy (``max_slots`` is
    read apart: a transfer's budget is the target's)."""
    found = []
    for call in calls:
        arguments = CALLBACK_KEYS.get(_name(call.func) or "")
        if arguments is None:
            continue
        where = f"{path.relative_to(ROOT)}:{line + call.lineno - 1} {_name(call.func)}(...)"
        given = dict(zip(arguments, call.args, strict=False))
        given.update({k.arg: k.value for k in call.keywords if k.arg in arguments})
        for argument, node in given.items():
            ok, value = _literal(node)
            if ok and arguments[argument] is not None:
                found.append(Copy(where, arguments[argument], value))
    return found


def copies(path: Path, every_d3ql: bool) -> tuple[list[Copy], list[Copy], int]:
    """The values stated by ``path``'s python blocks: ``(plain copies, D3QL-TL copies, number
    of D3QL copies)``. ``every_d3ql``: every ``D3QL(...)`` call is a copy (README.md), else only
    those on a decision-level env."""
    plain: list[Copy] = []
    transfer: list[Copy] = []
    n_d3ql = 0
    for line, code in python_blocks(path):
        tree = ast.parse(code)
        calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)]
        bound = {
            t.id: n.value
            for n in ast.walk(tree)
            if isinstance(n, ast.Assign)
            for t in n.targets
            if isinstance(t, ast.Name)
        }
        is_transfer = any(_name(c.func) == "TransferCallback" for c in calls)
        block_copies: list[Copy] = []
        has_d3ql = False
        for call in calls:
            where = f"{path.relative_to(ROOT)}:{line + call.lineno - 1} {_name(call.func)}(...)"
            name = _name(call.func)
            if name == "D3QL":
                env = call.args[1] if len(call.args) > 1 else None
                env = next((k.value for k in call.keywords if k.arg == "env"), env)
                if every_d3ql or (env is not None and _is_decision_env(env, bound)):
                    has_d3ql = True
                    block_copies += _keywords(call, where)
            elif name in WRAPPER_CALLS:
                block_copies += _keywords(call, where)
                block_copies += _defaults(call, where)
                inner = call.args[0] if call.args else None
                if isinstance(inner, ast.Call) and _name(inner.func) == "make":
                    block_copies += _keywords(inner, f"{where} (the wrapped env)")
            elif name == "make" and call.args and _is_decision_env(call.args[0], bound):
                block_copies += _keywords(call, where)
        if has_d3ql:
            block_copies += _callback_copies(path, line, calls)
        if has_d3ql and not is_transfer:
            for call in calls:
                where = f"{path.relative_to(ROOT)}:{line + call.lineno - 1} {_name(call.func)}(N)"
                value = _first_int(call)
                if value is None:
                    continue
                if _name(call.func) == "StopTrainingOnSlotBudget":
                    block_copies.append(Copy(where, "max_slots", value))
                elif _name(call.func) == "learn":
                    block_copies.append(Copy(where, "n_timesteps", value))
        n_d3ql += has_d3ql
        (transfer if is_transfer else plain).extend(block_copies)
    return plain, transfer, n_d3ql


def _number(text: str) -> tuple[Any, int | None]:
    """A prose number and its decimals (``None`` for an integer): "150 000", "1.5e5", "0.41"."""
    text = re.sub(r"[\s,_]", "", text)
    if re.fullmatch(r"\d+", text):
        return int(text), None
    value = float(text)
    if "e" in text:
        return int(value) if value.is_integer() else value, None
    return value, len(text.split(".")[1])


def prose_copies(path: Path) -> list[Copy]:
    found = []
    text = path.read_text()
    for pattern, key in PROSE:
        for m in re.finditer(pattern, text, re.I):
            value, digits = _number(m.group(1))
            where = (
                f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1} {m.group(0)!r}"
            )
            found.append(Copy(where, key, value, digits))
    return found


def _disagreeing(
    found: list[Copy], expected: dict[str, Any], source: str = "zoo_configs/d3ql.yml"
) -> list[str]:
    return [
        f"{c.where}: {c.key}={c.value!r}, {source}: {expected[c.key]!r}"
        for c in found
        if not c.agrees(expected[c.key])
    ]


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: p.name)
def test_python_blocks_agree_with_the_entry(path):
    plain, transfer, _ = copies(path, every_d3ql=path == README)
    expected = shipped()
    wrong = _disagreeing(plain, expected)
    tl_source = "zoo_configs/d3ql.yml with runners.TL_OVERRIDES (D3QL-TL)"
    wrong += _disagreeing(transfer, {**expected, **TL_OVERRIDES}, tl_source)
    assert not wrong, "copies of the shipped D3QL entry that differ from it:\n" + "\n".join(wrong)


def test_the_known_copies_are_found():
    """The parser sees the copies it guards (so a change of layout cannot hide them)."""
    plain, transfer, n_d3ql = copies(README, every_d3ql=True)
    assert n_d3ql >= 2  # "D3QL, the SB3 way" and the transfer example
    for key in (
        "learning_rate",
        "gamma",
        "net_arch",
        "max_slots",
        "n_timesteps",
        "reward_centering",
        "rate_horizon",
        "per_slot",
        "slot_progress",
        "features_extractor_class",
        "n_centers",
    ):
        assert any(c.key == key for c in plain), key
    assert {c.key for c in transfer} >= {"gamma", "learning_starts", "reward_centering", "per_slot"}
    plain, _, n_d3ql = copies(ROOT / "docs" / "d3ql.md", every_d3ql=False)
    assert n_d3ql >= 1
    assert {"segment", "random_start", "max_episode_steps"} <= {c.key for c in plain}
    prose = prose_copies(README) + prose_copies(ROOT / "docs" / "d3ql.md")
    assert {"per_slot", "segment", "max_episode_steps", "max_slots"} <= {c.key for c in prose}


@pytest.mark.parametrize("path", [README, *DOCS], ids=lambda p: p.name)
def test_prose_agrees_with_the_entry(path):
    wrong = _disagreeing(prose_copies(path), shipped())
    assert not wrong, "values in the text that differ from the shipped entry:\n" + "\n".join(wrong)


def test_the_decision_id_is_the_entry():
    """``UAVDataCollectionDecisions-v0``, which the README's examples train on, builds the
    entry's env: ``make_decision_env``'s defaults are the entry's, and the id overrides none."""
    expected = shipped()
    defaults = {
        name: p.default
        for name, p in inspect.signature(make_decision_env).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    for key in ("segment", "reward_offset", "random_start", "max_episode_steps", "zone_ends"):
        assert defaults[key] == expected[key], (key, defaults[key], expected[key])
    assert not gym.spec(DECISION_ID).kwargs
    env = gym.make(DECISION_ID)
    assert env.get_wrapper_attr("segment") == expected["segment"]
    assert env.get_wrapper_attr("reward_offset") == expected["reward_offset"]
    assert env.get_wrapper_attr("zone_ends") is expected["zone_ends"]
    assert env.unwrapped.random_start is expected["random_start"]
    env.close()


def _readme_env_ids() -> dict[str, str]:
    section = README.read_text().split("## The environment", 1)[1].split("\n## ", 1)[0]
    return dict(re.findall(r"^\| `([\w-]+-v\d+)` \| (.+?) \|$", section, re.M))


def test_readme_lists_every_registered_id():
    registered = {*envs.ENV_IDS, DECISION_ID}
    registered |= {
        i
        for i, spec in gym.registry.items()
        if str(spec.entry_point).startswith("envs.")  # every id this package registers
    }
    listed = _readme_env_ids()
    assert registered <= set(listed), f"not in the README's env table: {registered - set(listed)}"
    assert set(listed) <= registered, f"not registered: {set(listed) - registered}"
    assert all(len(what.split()) >= 3 for what in listed.values()), listed


def test_the_d3ql_tl_entry_of_the_zoo_guide_keeps_the_entrys_callbacks():
    # A `callback:` key replaces the entry's list, so the guide's D3QL-TL entry repeats it.
    text = (ROOT / "docs" / "zoo.md").read_text()
    section = text.split("## Transfer learning (D3QL-TL) as one config entry", 1)[1]
    block = re.search(r"```yaml\n(.*?)```", section, re.S).group(1)
    (target,) = yaml.safe_load(block).values()
    with open(ZOO_FILE) as f:
        entry = yaml.safe_load(f)[ZOO_ENV]

    def names(items):
        return [next(iter(i)) if isinstance(i, dict) else i for i in items]

    assert names(target["callback"])[0] == "sb3_d3ql.TransferCallback"
    assert names(target["callback"])[1:] == names(entry["callback"])
    step = ".GradientStepsPerSlot"
    assert _item(target["callback"], step) == _item(entry["callback"], step)
    rate = _item(target["callback"], ".GreedyRewardRate")
    assert rate["horizon"] == _item(entry["callback"], ".GreedyRewardRate")["horizon"]
    assert rate["initial"] is None and rate["prior_slots"] == rate["horizon"]
    assert target["learning_starts"] == TL_OVERRIDES["learning_starts"]
