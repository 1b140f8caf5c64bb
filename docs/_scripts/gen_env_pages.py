"""One MyST page per registered id (``environments/<Name>-v0.md``) and their index, generated
from what the library says about itself, as Gymnasium's ``docs/_scripts/gen_mds.py`` does:

* the sections of :class:`sar_gym.envs.SAREnv`'s docstring (``## Description``, ``## Action
  Space``, ... ``## Version History``), the env reference shared by every id;
* the docstring of the id's task, the :mod:`sar_gym.scenarios` function behind
  ``sar_gym.envs.tasks.TASKS[task]`` (every task is named as its scenario function);
* the live env: ``gym.make(id)``'s spaces, ``env.unwrapped.sar_spec`` (rods, dimension, root,
  ``u_max``, gains, dt, episode length) and the registered kwargs;
* the GIFs of ``_static/gifs/`` (``gen_gifs.py``): the analytic law, and a learned policy where
  ``results/<Name>-v0/model.zip`` is committed.

Run by ``docs/conf.py`` at every build (``python docs/_scripts/gen_env_pages.py [OUT]`` by
hand); a page is rewritten only when its text changes, so incremental builds stay incremental.
``tests/test_docs.py`` reads the spaces tables back with :func:`parse_spaces` and compares them
with the live spaces.
"""

from __future__ import annotations

import inspect
import json
import re
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from pages import drop_stale, write

DOCS = Path(__file__).resolve().parents[1]
GIFS = DOCS / "_static" / "gifs"
PREFIX = "sar_gym/"

# The SAREnv sections every page shows, in the docstring's order; "Description" is split into
# the task's own docstring and the system's, and "Morphology randomisation" only goes on the
# pages whose task can draw a tree per episode.
PER_TREE_SECTIONS = ("Morphology randomisation",)
TREE_TASKS = ("random_tree",)

_ROLE = re.compile(r":(?:py:)?(class|func|meth|mod|data|attr|obj|exc):`(~?)([^`]+)`")


def registered_ids() -> list[str]:
    """Every id in Gymnasium's registry under ``sar_gym/``, in registration order."""
    import sar_gym  # noqa: F401  (registers the ids)

    return [i for i in gym.registry if i.startswith(PREFIX)]


def page_name(env_id: str) -> str:
    """``sar_gym/TwoLink-v0`` -> ``TwoLink-v0`` (the page's file stem)."""
    return env_id.removeprefix(PREFIX)


def myst_roles(text: str, module: str | None = None) -> str:
    """Sphinx roles written for RST (``:class:`X```) as MyST roles; a bare name is taken as
    ``module``'s."""
    def sub(m: re.Match[str]) -> str:
        role, tilde, target = m[1], m[2], m[3]
        if module and "." not in target and role != "mod":
            target, tilde = f"{module}.{target}", "~"
        return f"{{py:{role}}}`{tilde}{target}`"

    return _ROLE.sub(sub, text)


def docstring_sections(doc: str) -> dict[str, str]:
    """A Markdown docstring's ``## Title`` sections, title -> body, in order."""
    sections: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in inspect.cleandoc(doc).splitlines():
        m = re.match(r"^## (.+?)\s*$", line)
        if m:
            current = sections.setdefault(m[1], [])
        elif current is not None:
            current.append(line)
    return {k: "\n".join(v).strip() for k, v in sections.items()}


def _split_table(text: str) -> tuple[str, list[str], str]:
    """(text before, the first pipe table's lines, text after)."""
    lines = text.splitlines()
    start = next((i for i, s in enumerate(lines) if s.lstrip().startswith("|")), None)
    if start is None:
        return text, [], ""
    end = start
    while end < len(lines) and lines[end].lstrip().startswith("|"):
        end += 1
    return "\n".join(lines[:start]), lines[start:end], "\n".join(lines[end:])


def id_rows(table: list[str], env_id: str) -> list[str]:
    """The header, rule and rows of SAREnv's id table that describe ``env_id`` (a row whose
    first cell is empty continues the row above it)."""
    out, mine = table[:2], False
    for row in table[2:]:
        first = row.strip().strip("|").split("|")[0].strip().strip("`")
        if first:
            mine = first == env_id
        if mine:
            out.append(row)
    return out if len(out) > 2 else []


def _fmt(x: Any) -> str:
    """A float32 bound as the shortest text that reads back to the same float32."""
    return str(np.float32(x))


def _uniform(a: np.ndarray, what: str) -> float:
    if not np.all(a == a.flat[0]):
        raise ValueError(f"{what} is not uniform: {a}")
    return float(a.flat[0])


def observation_fields(env: gym.Env) -> list[dict[str, Any]]:
    """Per field of a rod's row: its name, its index range in the row and its bounds, which the
    same field of every rod shares (checked against the live observation space)."""
    from sar_gym.envs.spec import FRAME_FIELD, OBS_FIELDS, TREE_FIELDS

    layout = env.unwrapped.sar_spec.obs
    space = env.observation_space
    low = np.asarray(space.low).reshape(layout.n_edges, layout.per_rod)
    high = np.asarray(space.high).reshape(layout.n_edges, layout.per_rod)
    names = (list(OBS_FIELDS) + ([FRAME_FIELD] if layout.frame else [])
             + (list(TREE_FIELDS) if layout.tree else []))
    fields = []
    for name in names:
        sl = layout.slice(name)
        fields.append({"field": name, "start": sl.start, "stop": sl.stop,
                       "low": _uniform(low[:, sl], f"{name}'s low"),
                       "high": _uniform(high[:, sl], f"{name}'s high")})
    covered = sorted(i for f in fields for i in range(f["start"], f["stop"]))
    if covered != list(range(layout.per_rod)):
        raise ValueError(f"the fields {names} do not cover a rod's row of {layout.per_rod}")
    return fields


def spaces_tables(env: gym.Env) -> str:
    """The machine-checked tables: both spaces (type, shape, dtype, bounds) and the
    observation's fields per rod."""
    act, obs = env.action_space, env.observation_space
    layout = env.unwrapped.sar_spec.obs
    lines = ["| space | type | shape | dtype | low | high |", "|---|---|---|---|---|---|",
             f"| action | `{type(act).__name__}` | `{act.shape}` | `{act.dtype}` | "
             f"`{_fmt(_uniform(act.low, 'action low'))}` | "
             f"`{_fmt(_uniform(act.high, 'action high'))}` |",
             f"| observation | `{type(obs).__name__}` | `{obs.shape}` | `{obs.dtype}` | "
             "per field, below | per field, below |", "",
             f"The observation is {layout.n_edges} rows of {layout.per_rod} numbers, one per rod "
             f"j = 1 … {layout.n_edges}: entry k of rod j's row is at index "
             f"{layout.per_rod}(j − 1) + k, and every rod's row has these bounds.", "",
             "| field | k | low | high |", "|---|---|---|---|"]
    for f in observation_fields(env):
        k = (f"{f['start']}" if f["stop"] == f["start"] + 1
             else f"{f['start']}–{f['stop'] - 1}")
        lines.append(f"| `{f['field']}` | {k} | `{_fmt(f['low'])}` | `{_fmt(f['high'])}` |")
    return "\n".join(lines)


def parse_spaces(text: str) -> dict[str, Any]:
    """Read a page's spaces tables back: ``{"action": {...}, "observation": {...},
    "fields": [...]}`` with the shapes as tuples and the bounds as floats."""
    rows: dict[str, Any] = {"fields": []}
    for line in text.splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0] in ("action", "observation"):
            shape = tuple(int(s) for s in re.findall(r"\d+", cells[2]))
            entry = {"type": cells[1], "shape": shape, "dtype": cells[3]}
            if cells[0] == "action":
                entry.update(low=float(cells[4]), high=float(cells[5]))
            rows[cells[0]] = entry
        elif len(cells) == 4 and line.startswith("| `") and re.match(r"^\d+(–\d+)?$", cells[1]):
            lo, _, hi = cells[1].partition("–")
            rows["fields"].append({"field": cells[0], "start": int(lo),
                                   "stop": int(hi or lo) + 1, "low": float(cells[2]),
                                   "high": float(cells[3])})
    return rows


def _task_doc(task: str) -> tuple[str, str]:
    """The scenario function behind ``task`` (``module.name``) and its docstring as MyST."""
    from sar_gym import scenarios
    from sar_gym.envs.tasks import TASKS

    if task not in TASKS:
        raise ValueError(f"task {task!r} is not in sar_gym.envs.tasks.TASKS ({sorted(TASKS)})")
    fn = getattr(scenarios, task, None)
    if fn is None:
        raise ValueError(f"task {task!r} has no function of that name in sar_gym.scenarios")
    return f"sar_gym.scenarios.{task}", myst_roles(inspect.getdoc(fn) or "", "sar_gym.scenarios")


def _gifs(name: str, learned_label: str | None) -> str:
    law = GIFS / f"{name}.gif"
    learned = GIFS / f"{name}-learned.gif"
    cycle = GIFS / f"{name}-cycle.gif"
    if not law.exists():
        return ("```{note}\nNo GIF yet: run `python docs/_scripts/gen_gifs.py` and commit "
                "`docs/_static/gifs/`.\n```")
    head = ["the analytic law (paper gains)"]
    cells = [f"![{name}, the analytic law](../_static/gifs/{law.name})"]
    if learned.exists():
        head.append(learned_label or "a learned policy")
        cells.append(f"![{name}, a learned policy](../_static/gifs/{learned.name})")
    if cycle.exists():
        head.append("the shape cycle closed on the turn (`shape_cycle_feedback`)")
        cells.append(f"![{name}, the closed shape cycle](../_static/gifs/{cycle.name})")
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head),
                      "| " + " | ".join(cells) + " |"])


def learned_label(name: str) -> str | None:
    """What the committed run at ``results/<name>`` is (its ``policy.json``), or None."""
    run = DOCS.parent / "results" / name
    if not (run / "model.zip").exists() or not (run / "policy.json").exists():
        return None
    meta = json.loads((run / "policy.json").read_text())
    variant = meta.get("variant") or ("ppo_residual" if meta.get("residual_scale") else "ppo")
    steps = meta.get("config", {}).get("n_timesteps")
    return (f"learned: `{variant}` (`results/{name}/`"
            + (f", {int(steps):,} steps)" if steps else ")"))


def env_page(env_id: str, doc: dict[str, str]) -> str:
    """The page of ``env_id``."""
    name = page_name(env_id)
    kwargs = dict(gym.registry[env_id].kwargs)
    env = gym.make(env_id)
    try:
        spec = env.unwrapped.sar_spec
        fn, task_doc = _task_doc(kwargs["task"])
        summary = task_doc.split("\n\n")[0].replace("\n", " ")
        extra = {k: v for k, v in kwargs.items() if k != "task"}
        collisions = kwargs.get("collisions", "off")
        facts = [
            ("Action Space", f"`{env.action_space}`"),
            ("Observation Space", f"`Box(low, high, {env.observation_space.shape}, "
                                  f"{env.observation_space.dtype})`"),
            ("import", f'`gym.make("{env_id}")`'),
            ("vector env", f'`gym.make_vec("{env_id}", num_envs, '
                           'vectorization_mode="vector_entry_point")`'),
            ("task", f"`{kwargs['task']}`: {{py:func}}`{fn}`"),
            ("rods, dimension, root", f"{spec.n_edges}, {spec.dim}-D, `{spec.root}`"),
            ("control period, episode", f"{spec.dt:g} s, {spec.max_episode_steps} steps "
                                        f"({spec.dt * spec.max_episode_steps:g} s)"),
            ("u_max, gains", f"{spec.u_max:.4g} m/s², k_c = {spec.kc:g}, k_v = {spec.kv:g}"),
            ("collisions", f"`{collisions}`"),
            ("registered kwargs", f"`{json.dumps(extra)}`" if extra else "none"),
        ]
        parts = [f"# {name}", "", f"{summary}", "", _gifs(name, learned_label(name)), "",
                 "| | |", "|---|---|", *[f"| {k} | {v} |" for k, v in facts], "",
                 "The GIFs: seed 0, the first seconds of an episode from the default "
                 "(random) start, `render_mode=\"rgb_array\"` (`docs/_scripts/gen_gifs.py`).",
                 "", "## Spaces", "",
                 "This id's spaces, read from `gym.make` when this page was built:", "",
                 spaces_tables(env), "", "## Description", "",
                 f"### The task: {{py:func}}`{fn}`", "",
                 # the summary above is its first paragraph: the rest, where there is more
                 task_doc.partition("\n\n")[2].strip() or task_doc, ""]
        before, table, after = _split_table(doc.get("Description", ""))
        rows = id_rows(table, env_id)
        parts += ["### The system", "", myst_roles(before.strip(), "sar_gym.envs")]
        if rows:
            parts += ["", *rows]
        parts += ["", myst_roles(after.strip(), "sar_gym.envs"), ""]
        for title, body in doc.items():
            if title == "Description":
                continue
            if title in PER_TREE_SECTIONS and kwargs["task"] not in TREE_TASKS:
                continue
            parts += [f"## {title}", "", myst_roles(body, "sar_gym.envs"), ""]
    finally:
        env.close()
    return "\n".join(parts).rstrip() + "\n"


def index_page(ids: list[str]) -> str:
    """environments/index.md: one row per id, and the toctree."""
    lines = ["# Environments", "",
             "Every id is registered when `sar_gym` is imported. Each page below is generated "
             "from the env's docstring, its task's docstring and the live env "
             "(`docs/_scripts/gen_env_pages.py`), so its tables are the env's own.", "",
             "```python", "import gymnasium as gym", "import sar_gym", "",
             'env = gym.make("sar_gym/FiveLink-v0", render_mode="rgb_array")', "```", "",
             "| id | task | rods | dim | action | observation |", "|---|---|---|---|---|---|"]
    for env_id in ids:
        env = gym.make(env_id)
        try:
            spec = env.unwrapped.sar_spec
            _, doc = _task_doc(gym.registry[env_id].kwargs["task"])
            summary = doc.split("\n\n")[0].replace("\n", " ").replace("|", "\\|")
            lines.append(f"| [`{env_id}`]({page_name(env_id)}.md) | {summary} | "
                         f"{spec.n_edges} | {spec.dim} | `{env.action_space.shape}` | "
                         f"`{env.observation_space.shape}` |")
        finally:
            env.close()
    lines += ["", "```{toctree}", ":hidden:", "", *[page_name(i) for i in ids], "```", ""]
    return "\n".join(lines)


def main(out: Path | str = DOCS / "environments") -> list[Path]:
    """Write every page into ``out`` (and drop pages of ids no longer registered)."""
    from sar_gym.envs import SAREnv

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ids = registered_ids()
    doc = docstring_sections(SAREnv.__doc__ or "")
    missing = {"Description", "Action Space", "Observation Space", "Rewards", "Starting State",
               "Episode End", "Arguments", "Version History"} - set(doc)
    if missing:
        raise ValueError(f"SAREnv's docstring lacks the sections {sorted(missing)}")
    written = []
    for env_id in ids:
        path = out / f"{page_name(env_id)}.md"
        write(path, env_page(env_id, doc))
        written.append(path)
    write(out / "index.md", index_page(ids))
    drop_stale(out, written)
    return written


if __name__ == "__main__":
    for p in main(*sys.argv[1:2]):
        print(p)
