"""docs/results.md, written from the MLflow store: the runs `make reference-runs` makes, found by their names.

Every table cell comes from a named run (``logger.run_name``): training runs ``<recipe>-seed<k>``, evaluations
``<training run>@<condition>``. A table whose runs the store lacks says which command makes them; after a plain
``make train`` the paper recipe's section is there, from that run. Imports nothing from the project: the names
and the commands are `scripts/reference_runs.py`'s, the numbers MLflow's.
"""

from __future__ import annotations

import ast
import statistics
from collections.abc import Callable
from pathlib import Path

from src.tracking.figures import history

SEEDS = (0, 1, 2)
PAPER = {"val_action_acc": 0.973, "val_arg_acc": 0.995, "long_action_acc": 0.91}
MAKE = "make reference-runs"  # the command that makes every named run
LONG_AT_PAPER_RATE = "python train.py experiment=paper data.long_failure_p=0.2"


def named_runs(client, experiment: str) -> dict[str, object]:
    """The newest FINISHED run of every run name in ``experiment``."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return {}
    found = {}
    runs = client.search_runs(
        [exp.experiment_id], "attributes.status = 'FINISHED'", order_by=["attributes.start_time DESC"], max_results=5000
    )
    for run in runs:
        found.setdefault(run.data.tags.get("mlflow.runName"), run)
    return found


def command(run) -> str:
    """The command that made ``run`` (its entry point and overrides, as logged), for a table's command column."""
    script = "evaluate.py" if run.data.tags.get("run_type") == "eval" else "train.py"
    overrides = run.data.tags.get("overrides", "")
    return f"python {script} {overrides if overrides != '(none)' else ''}".strip()


def _or_dash(v) -> str:
    return "—" if v is None else str(v)


def _ratio(v: float | None) -> str:
    return "—" if v is None else f"{v:.2f}x"


def _f(v, digits: int = 4) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def success(run, policy: str = "lstm") -> str:
    """A policy's closed-loop success with its 95% interval, from an evaluation run's metrics."""
    if run is None or f"{policy}/success_rate" not in run.data.metrics:
        return "—"
    m = run.data.metrics
    return (
        f"{m[f'{policy}/success_rate']:.4f} [{m[f'{policy}/success_ci_low']:.4f}, {m[f'{policy}/success_ci_high']:.4f}]"
    )


def _rate(run, policy: str = "lstm") -> float | None:
    return None if run is None else run.data.metrics.get(f"{policy}/success_rate")


def spread(values: list[float | None], digits: int = 4) -> str:
    """mean [min, max] over seeds, or the one value, or a dash."""
    vs = [v for v in values if v is not None]
    if not vs:
        return "—"
    if len(vs) == 1:
        return _f(vs[0], digits)
    return f"{statistics.mean(vs):.{digits}f} [{min(vs):.{digits}f}, {max(vs):.{digits}f}]"


def best(client, run, key: str) -> float | None:
    _, ys = history(client, run.info.run_id, key)
    return max(ys) if ys else None


# Fig. 7a, read as the paper describes it: validation "deviates" from training once it stays above this multiple of
# the training loss; a "spike" is a loss after epoch 120 measured against the median of epochs 100 to 150.
DEVIATES = 1.5
SPIKE_AFTER, SPIKE_BASE = 120, (100, 150)


def fig7a_shape(client, run) -> tuple[int | None, float | None, float | None]:
    """Fig. 7a as the paper describes it ("immediately after the first 15 epochs, the validation loss starts to
    deviate from the training loss"; "the spike observed after 120 epochs"): the first epoch from which the
    validation action loss stays above `DEVIATES` times the training action loss, and the largest training and
    validation action losses from epoch `SPIKE_AFTER` on over their medians of epochs `SPIKE_BASE`."""
    epochs, val = history(client, run.info.run_id, "val/action_loss")
    t_epochs, train = history(client, run.info.run_id, "train/action_loss")
    train_at = dict(zip(t_epochs, train, strict=True))
    pairs = [(e, train_at[e], v) for e, v in zip(epochs, val, strict=True) if e in train_at]
    if not pairs:
        return None, None, None
    leaves = None
    for e, t, v in reversed(pairs):
        if v < DEVIATES * t:
            break
        leaves = e

    def spike(points: list[tuple[int, float]]) -> float | None:
        base = [v for e, v in points if SPIKE_BASE[0] <= e <= SPIKE_BASE[1]]
        late = [v for e, v in points if e >= SPIKE_AFTER]
        return max(late) / statistics.median(base) if late and base and statistics.median(base) > 0 else None

    return leaves, spike([(e, t) for e, t, _ in pairs]), spike([(e, v) for e, _, v in pairs])


def paper_section(client, runs: dict) -> list[str]:
    seeds = [s for s in SEEDS if f"paper-seed{s}" in runs]
    lines = ["## The paper's recipe (Table I)", ""]
    if not seeds:
        return [*lines, f"No run named `paper-seed0` in this store: `make train` (or `{MAKE}`) makes it.", ""]
    lines += [
        "Teacher-forced accuracy on held-out expert sequences: val (<= 30 steps, the best epoch), test (1,000 "
        "episodes at the paper's failure rate 0.2, at the best checkpoint), the long split (31-100 steps, never seen "
        "in training, drawn at failure_p 0.5), and closed-loop success on the grid (10,000 batched episodes at "
        "failure_p 0.2, with 95% Wilson intervals).",
        "",
        "| run | val action | val arg | test action | test arg | long action (0.5) | long arg (0.5) "
        "| closed loop 0.2 | fit | command |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| the paper (Keras) | {PAPER['val_action_acc']} | {PAPER['val_arg_acc']} | — | — "
        f'| {PAPER["long_action_acc"]} ("maxlen = 100", failure rate not given) | — | not reported | — | — |',
    ]
    cols = {k: [] for k in ("va", "vg", "ta", "tg", "la", "lg", "cl")}
    for s in seeds:
        r, ev = runs[f"paper-seed{s}"], runs.get(f"paper-seed{s}@grid-0.2")
        row = {
            "va": best(client, r, "val/action_acc"),
            "vg": best(client, r, "val/arg_acc"),
            "ta": r.data.metrics.get("test/action_acc"),
            "tg": r.data.metrics.get("test/arg_acc"),
            "la": r.data.metrics.get("long/action_acc"),
            "lg": r.data.metrics.get("long/arg_acc"),
            "cl": _rate(ev),
        }
        for k, v in row.items():
            cols[k].append(v)
        fit = r.data.metrics.get("time/fit_seconds")
        lines.append(
            f"| `paper-seed{s}` | {_f(row['va'])} | {_f(row['vg'])} | {_f(row['ta'])} | {_f(row['tg'])} "
            f"| {_f(row['la'])} | {_f(row['lg'])} | {success(ev)} | {_f(fit / 60 if fit else None, 1)} min "
            f"| `{command(r)}` |"
        )
    if len(seeds) > 1:
        lines.append(
            f"| mean [min, max] | {spread(cols['va'])} | {spread(cols['vg'])} | {spread(cols['ta'])} "
            f"| {spread(cols['tg'])} | {spread(cols['la'])} | {spread(cols['lg'])} | {spread(cols['cl'])} | | |"
        )
    lines += [
        "",
        "The long split at the paper's failure rate: at failure_p 0.2 an expert episode almost never runs past 30 "
        f"steps, so no long split of 31-100 steps can be drawn (`{LONG_AT_PAPER_RATE}` says so in one line: 5 of "
        '1,010,001 episodes drawn had such a length). Read literally, the paper\'s "maxlen = 100" at 0.2 is every '
        "episode up to 100 steps at that rate, which is the test split's distribution (episodes of over 30 steps "
        "are that rare): its action accuracy is the test column.",
    ]
    shapes = [(s, *fig7a_shape(client, runs[f"paper-seed{s}"])) for s in seeds]
    lines += [
        "",
        "Fig. 7a's shape, as the paper describes it (\"immediately after the first 15 epochs, the validation loss "
        'starts to deviate from the training loss"; "the spike observed after 120 epochs"): per seed, the first '
        f"epoch from which the validation action loss stays above {DEVIATES}x the training action loss, and the "
        f"largest action loss after epoch {SPIKE_AFTER} over its median of epochs {SPIKE_BASE[0]}-{SPIKE_BASE[1]} "
        "(training, validation):",
        "",
        f"| run | validation stays above {DEVIATES}x training from epoch | spike after epoch {SPIKE_AFTER}: training "
        "| validation |",
        "|---|---|---|---|",
        *(f"| `paper-seed{s}` | {_or_dash(e)} | {_ratio(t)} | {_ratio(v)} |" for s, e, t, v in shapes),
        "",
    ]
    figs = "paper_seeds" if len(seeds) > 1 else "paper-seed0"
    lines += [f"Figures: `docs/figures/fig6a_action_accuracy.png` ... (`paper-seed{seeds[0]}`)"
              + (f", and the mean with a min-max band over the seeds, `docs/figures/{figs}_fig6a_action_accuracy.png` ..." if len(seeds) > 1 else "")
              + ".", ""]  # fmt: skip
    return lines


def _simple_section(title: str, rows: list[tuple[str, str | None]], runs: dict, text: str) -> list[str]:
    lines = [
        f"## {title}",
        "",
        text,
        "",
        "| run | val action | long action | closed loop 0.2 | command |",
        "|---|---|---|---|---|",
    ]
    have = False
    for name, ev_name in rows:
        r = runs.get(name)
        if r is None:
            continue
        have = True
        ev = runs.get(ev_name) if ev_name else None
        lines.append(
            f"| `{name}` | {_f(r.data.metrics.get('val/action_acc'))} | {_f(r.data.metrics.get('long/action_acc'))} "
            f"| {success(ev)} | `{command(r)}` |"
        )
    if not have:
        lines = [f"## {title}", "", f"Not in this store: `{MAKE}` makes it.", ""]
    return [*lines, ""]


def robust_section(runs: dict, conditions: dict[str, str]) -> list[str]:
    seeds = [s for s in SEEDS if f"robust-seed{s}" in runs]
    lines = ["## `robust`: held-out failures", ""]
    if not seeds:
        return [*lines, f"Not in this store: `{MAKE}` makes it.", ""]
    lines += [
        "Closed-loop success on the grid, 10,000 batched episodes per cell (95% Wilson intervals); the expert meets "
        "the same episodes. Profiles: `paper` (the paper's failure model), `wide` (misplaces up to two cells away "
        "and onto start cells or TEMP, 5% of places dropping the cube on the way), `adversarial`; people: a person "
        "moves a resting cube after an action with probability 0.1 and each cube on its goal with 0.05.",
        "",
        "| run | " + " | ".join(conditions) + " | expert, every column |",
        "|---|" + "---|" * (len(conditions) + 1),
    ]
    per = {c: [] for c in conditions}
    for s in seeds:
        cells, experts = [], []
        for cond in conditions:
            ev = runs.get(f"robust-seed{s}@{cond}")
            per[cond].append(_rate(ev))
            cells.append(success(ev))
            experts.append(_rate(ev, "expert"))
        shown = [e for e in experts if e is not None]
        lines.append(f"| `robust-seed{s}` | " + " | ".join(cells) + f" | {_f(min(shown)) if shown else '—'} (lowest) |")
    if len(seeds) > 1:
        lines.append("| mean [min, max] | " + " | ".join(spread(per[c]) for c in conditions) + " | |")
    ev = runs.get("robust-seed0@wide-0.5")
    lines += ["", f"Each cell: `{command(ev)}` with that column's profile and rate." if ev else "", ""]
    return lines


# Trained on transpositions and 3-cycles: the set network as `experiment=permute` has it, without its End gate, and
# without it but with the goal bits.
CYCLES23_RUNS = ("permute-cycles23-seed0", "permute-nogate-cycles23-seed0", "permute-goalbits-cycles23-seed0")


def permute_section(client, runs: dict) -> list[str]:
    seeds = [s for s in SEEDS if f"permute-seed{s}" in runs]
    lines = ["## N cubes (`task=permute`)", ""]
    if not seeds:
        return [*lines, f"Not in this store: `{MAKE}` makes it.", ""]
    ns = (2, 3, 4, 5, 6)
    lines += [
        "Closed-loop success on the grid at failure_p 0.2 (the training failure model, `wide`), derangements (every "
        "cube moves), 10,000 batched episodes per cell for the networks and the expert, 500 one at a time for "
        "FF-Replan and the open-loop plan; the recipes were trained on 2 to 4 cubes, so 5 and 6 are held out.",
        "",
        "| policy | " + " | ".join(f"N = {n}" for n in ns) + " |",
        "|---|" + "---|" * len(ns),
    ]
    set_rates = {n: [_rate(runs.get(f"permute-seed{s}@n{n}")) for s in seeds] for n in ns}
    lines.append("| set network (`experiment=permute`), seeds " + "/".join(map(str, seeds)) + " | "
                 + " | ".join(spread(set_rates[n]) for n in ns) + " |")  # fmt: skip
    slots = {n: _rate(runs.get(f"permute-slots-seed0@n{n}")) for n in ns}
    lines.append(
        "| slots network (`encoding=slots model=lstm3`), seed 0 | "
        + " | ".join(
            _f(slots[n]) if slots[n] is not None else "— (4 slots)" if n > 4 and any(slots.values()) else "—"
            for n in ns
        )
        + " |"
    )
    expert = {n: [_rate(runs.get(f"permute-seed{s}@n{n}"), "expert") for s in seeds] for n in ns}
    lines.append("| expert | " + " | ".join(spread(expert[n]) for n in ns) + " |")
    for policy, label in (("pddl", "FF-Replan (Fast Downward)"), ("open_loop", "open-loop plan")):
        lines.append(
            f"| {label} | " + " | ".join(success(runs.get(f"permute-seed0@n{n}-planners"), policy) for n in ns) + " |"
        )
    ev = runs.get("permute-seed0@n4")
    lines += ["", f"Each network cell: `{command(ev)}` with that N." if ev else "", ""]
    people = [runs.get(f"permute-seed{s}@n4-wide-people") for s in seeds]
    lines += [
        "N = 4 with the `wide` profile and people: " + ", ".join(f"`permute-seed{s}` {success(r)}" for s, r in zip(seeds, people, strict=True)) + ".",
        "",
    ]  # fmt: skip
    sweep = runs.get("permute-seed0@n4-sweep")
    if sweep is not None:
        # evaluate.py logs `eval.sweep` as one param, the dict's repr.
        values = (ast.literal_eval(sweep.data.params.get("eval.sweep", "{}")) or {}).get("failure_p") or []
        lines += ["Success against failure_p at N = 4 (`permute-seed0`, 10,000 batched episodes per point):", "",
                  "| failure_p | " + " | ".join(f"{v:g}" for v in values) + " |", "|---|" + "---|" * len(values)]  # fmt: skip
        for policy in ("lstm", "expert"):
            _, ys = history(client, sweep.info.run_id, f"{policy}/sweep_failure_p/success_rate")
            lines.append(f"| {'set network' if policy == 'lstm' else policy} | " + " | ".join(_f(y) for y in ys) + " |")
        lines += ["", f"`{command(sweep)}`", ""]
    types = ("4", "5", "2+2", "2+3")
    variants = [name for name in CYCLES23_RUNS if any(runs.get(f"{name}@{k}") for k in types)]
    if variants:
        held = {k: runs.get(f"{variants[0]}@{k}") for k in types}
        lines += [
            "Held-out goal structure: trained on transpositions and 3-cycles (2 to 5 cubes; the other cubes stay "
            "home), evaluated at 5 cubes on cycle types it never saw (10,000 batched episodes each):", "",
            "| cycle type | 4 | 5 | 2+2 | 2+3 |", "|---|---|---|---|---|",
            *(f"| `{name}` | " + " | ".join(success(runs.get(f"{name}@{k}")) for k in types) + " |" for name in variants),
            "| expert | " + " | ".join(_f(_rate(held[k], "expert")) for k in types) + " |", "",
            *(f"- `{name}`: `{command(runs[name])}`" for name in variants if name in runs), "",
        ]  # fmt: skip
    return lines


def arm_section(runs: dict) -> list[str]:
    rows = [(name, r) for name, r in runs.items() if name and "@arm-" in name]
    lines = ["## The arm (robosuite)", ""]
    if not rows:
        return [*lines, f"Not in this store: `{MAKE}` makes it.", ""]
    lines += [
        "Closed loop on a simulated arm, failure_p 0.2 (the checkpoint's failure model), the expert on the same "
        "episodes; injected failures are recovered where the episode succeeds.",
        "",
        "| run | LSTM | expert | injected / recovered (LSTM) | physical failures | wall s / episode (median) | command |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in sorted(rows):
        m = r.data.metrics
        injected = sum(m.get(f"lstm/injected_{k}", 0) for k in ("pick_slip", "misplace", "carry_drop"))
        recovered = sum(m.get(f"lstm/recovered_{k}", 0) for k in ("pick_slip", "misplace", "carry_drop"))
        episodes = int(m.get("lstm/episodes", 0))
        wins = round(m.get("lstm/success_rate", 0) * episodes)
        lines.append(
            f"| `{name}` | {wins}/{episodes} = {success(r)} | {_f(m.get('expert/success_rate'), 2)} "
            f"| {int(injected)} / {int(recovered)} | {int(m.get('lstm/physical_failures', 0))} "
            f"| {_f(m.get('lstm/wall_s_median'), 1)} | `{command(r)}` |"
        )
    return [*lines, ""]


ROBUST_CONDITIONS = ("paper-0.2", "paper-0.5", "wide-0.2", "wide-0.5", "wide-people-0.2", "adversarial-0.2")


def write_results(client, experiment: str, out_md: Path, draw: Callable[[dict], list[str]] | None = None) -> Path:
    """docs/results.md from the store's named runs; ``draw(runs)``, if given, draws the figures and returns lines to
    add about them."""
    runs = named_runs(client, experiment)
    lines = [
        "# Results",
        "",
        f"Written by `python figures.py --all` from the MLflow store, every number from a run named in its row; "
        f"`{MAKE}` makes every run (its steps: `python scripts/reference_runs.py --list`). Accuracies are "
        "teacher-forced per-step accuracies on held-out expert sequences; closed-loop rates are `evaluate.py` "
        "summaries with 95% Wilson intervals.",
        "",
        *paper_section(client, runs),
        *_simple_section(
            "`fast`",
            [("fast-seed0", "fast-seed0@grid-0.2")],
            runs,
            "The paper's network with 10,000 episodes, batch 64 and a cosine-annealed 2e-2 learning rate, stopped early.",
        ),  # fmt: skip
        *robust_section(runs, dict.fromkeys(ROBUST_CONDITIONS, "")),
        *permute_section(client, runs),
        *arm_section(runs),
    ]
    if draw is not None:
        lines += draw(runs)
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text("\n".join(lines).rstrip() + "\n")
    return out_md


def _only(*prefixes: str) -> str:
    return f'`{MAKE} ARGS="--only {" ".join(prefixes)}"`'


def _seeds_of(runs: dict, name: str, policy: str = "lstm") -> str:
    """A closed-loop rate over the seeds' evaluation runs ``name`` (with ``{s}`` for the seed): mean [min, max]."""
    return spread([_rate(runs.get(name.format(s=s)), policy) for s in SEEDS])


def readme_results(client, runs: dict) -> list[str]:
    """The README's table of current results: at most ten rows, each with the command that makes its runs."""
    seeds = [runs[f"paper-seed{s}"] for s in SEEDS if f"paper-seed{s}" in runs]
    shapes = [fig7a_shape(client, r) for r in seeds]
    rows = [
        ("The paper's recipe: val action / argument accuracy (the paper: 0.973 / 0.995)",
         f"{spread([best(client, r, 'val/action_acc') for r in seeds])} / "
         f"{spread([best(client, r, 'val/arg_acc') for r in seeds])}", _only("paper-seed")),
        ("The paper's recipe: action accuracy on 31-100-step episodes drawn at failure_p 0.5 / on episodes at the "
         "paper's 0.2, where 5 in a million run past 30 steps (the paper: 0.91 at \"maxlen = 100\")",
         f"{spread([r.data.metrics.get('long/action_acc') for r in seeds])} / "
         f"{spread([r.data.metrics.get('test/action_acc') for r in seeds])}", _only("paper-seed")),
        (f"The paper's recipe, Fig. 7a: validation loss stays above {DEVIATES}x training from epoch (the paper: about "
         f"15) / largest validation loss after epoch {SPIKE_AFTER} over its median (the paper: a spike)",
         ", ".join(_or_dash(e) for e, _, _ in shapes) + " / " + ", ".join(_ratio(v) for _, _, v in shapes)
         if shapes else "—", _only("paper-seed")),
        ("The paper's recipe: closed loop on the grid, failure_p 0.2", _seeds_of(runs, "paper-seed{s}@grid-0.2"),
         _only("paper-seed")),
        ("`fast`: val action accuracy / closed loop, failure_p 0.2",
         f"{_f(best(client, runs['fast-seed0'], 'val/action_acc')) if 'fast-seed0' in runs else '—'} / "
         f"{success(runs.get('fast-seed0@grid-0.2'))}", _only("fast")),
        ("`robust`: closed loop on held-out failures, `wide` 0.5 / `wide` + people 0.2 / `adversarial` 0.2",
         " / ".join(_seeds_of(runs, f"robust-seed{{s}}@{c}") for c in ("wide-0.5", "wide-people-0.2", "adversarial-0.2")),
         _only("robust-seed")),
        ("`permute`, N cubes: closed loop at 4 cubes (trained on 2 to 4) / 6 cubes (held out)",
         f"{_seeds_of(runs, 'permute-seed{s}@n4')} / {_seeds_of(runs, 'permute-seed{s}@n6')}", _only("permute-seed")),
        ("`permute`: 6 cubes, FF-Replan (Fast Downward) / the open-loop plan, same episodes",
         f"{success(runs.get('permute-seed0@n6-planners'), 'pddl')} / "
         f"{success(runs.get('permute-seed0@n6-planners'), 'open_loop')}", _only("permute-seed0@n6-planners")),
        ("Trained on transpositions and 3-cycles, 5 cubes on held-out cycle types 2+2 / 2+3 / 5",
         " / ".join(success(runs.get(f"permute-cycles23-seed0@{k}")) for k in ("2+2", "2+3", "5")),
         _only("permute-cycles23")),
    ]  # fmt: skip
    lines = ["| result | measured (seeds: mean [min, max]) | reproduce |", "|---|---|---|"]
    return [*lines, *(f"| {what} | {value} | {cmd} |" for what, value, cmd in rows)]


def readme_robots(runs: dict) -> list[str]:
    """The README's robot table: each arm's closed loop with the swap (state and camera observers) and 3 cubes."""
    robots = sorted({n.split("@arm-")[1].split("-")[0] for n in runs if n and "@arm-" in n})
    cols = (("swap, state observer", "robust-seed0@arm-{r}"), ("swap, camera", "robust-seed0@arm-{r}-camera"),
            ("3 cubes, state observer", "permute-seed0@arm-{r}-state-n3"),
            ("3 cubes, camera", "permute-seed0@arm-{r}-camera-n3"))  # fmt: skip
    lines = [
        "Closed loop at failure_p 0.2 (the checkpoint's failure model), successes / episodes, the expert on the same "
        f"episodes in brackets: {_only('robust-seed0@arm', 'permute-seed0@arm')}.",
        "",
        "| robot | " + " | ".join(c for c, _ in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    if not robots:
        return [f"Not in this store: {_only('robust-seed0@arm', 'permute-seed0@arm')} makes it."]
    for robot in robots:
        cells = []
        for _, name in cols:
            r = runs.get(name.format(r=robot))
            if r is None:
                cells.append("—")
                continue
            m = r.data.metrics
            n = int(m.get("lstm/episodes", 0))
            cells.append(
                f"{round(m.get('lstm/success_rate', 0) * n)}/{n} ({round(m.get('expert/success_rate', 0) * n)}/{n})"
            )
        lines.append(f"| {robot} | " + " | ".join(cells) + " |")
    return lines


def write_readme_tables(client, experiment: str, readme: Path) -> Path:
    """Replace the README's result and robot tables (between their ``<!-- name:start -->`` and ``<!-- name:end -->``
    markers) with the store's."""
    runs = named_runs(client, experiment)
    text = readme.read_text()
    for name, lines in (("results", readme_results(client, runs)), ("robots", readme_robots(runs))):
        start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
        if start not in text or end not in text:
            raise ValueError(f"{readme} has no {start} ... {end} block")
        head, rest = text.split(start, 1)
        text = head + start + "\n" + "\n".join(lines) + "\n" + end + rest.split(end, 1)[1]
    readme.write_text(text)
    return readme
