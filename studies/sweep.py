"""Sensitivity maps: the paired difference between two configurations over a grid of two parameters.

``run_sweep(x, y, configurations=(A, B), ...)`` (``cotransport sweep``) runs,
for every cell of the grid, a study of both configurations on the same
scenes and people, and measures the paired difference B - A in
collision-free success, mean peak human force and mean time above 30 N,
each with its 95 % bootstrap interval (:func:`cotransport.studies.table.make_table`).
An axis is ``NAME=v1,v2,...`` with NAME one of

* ``population.FIELD.HYPER``: a number of a population parameter's
  distribution, e.g. ``population.human.model.resist_approach_Ns_per_m.median``;
* ``scenes.OPTION``: an option of the scene distribution, e.g.
  ``scenes.human_only_probability`` (:class:`~cotransport.studies.random_scenarios.PaperScenes`);
* any scenario field, set on every trial as ``--set`` does, e.g.
  ``controller.arbiter.delta_thr`` or ``controller.p``.

Every cell is a study folder of its own, ``DIR/cells/xI_yJ/`` (``scenarios/``,
``results.csv``, ``collisions.csv``, ``table.json``, ``table.md``); all cells' trials run in one
pool of local processes or on Dask, each appended to its cell's
``results.csv`` as it finishes, so ``resume=True`` runs only what is
missing. The sweep writes ``sweep.csv`` (a row per cell), ``sweep.json`` (the
spec and the cells) and ``sweep.png/pdf`` (a heat map per metric, the
interval written in each cell, cells whose interval contains zero hatched).
"""

from __future__ import annotations

import copy
import csv
import dataclasses as dc
import json
import time
from pathlib import Path

import numpy as np

from cotransport.diagrams.scenario import Scenario, ScenarioError, apply_overrides, save_scenario, validate
from cotransport.studies.engine import Executor, executor_for, read_rows
from cotransport.studies.plots import pyplot, save_figure
from cotransport.studies.population import (Population, PopulationError, apply_human, check_parameter, draw_human,
                                            load_population, split_for_draws)
from cotransport.studies.random_scenarios import DrawnScenes, scene_options
from cotransport.studies.study import StudyTrial, run_study_trials
from cotransport.studies.table import make_table, table_markdown

DIFFERENCES = (("success", "collision-free success"), ("peak_human_force_N", "mean peak human force, N"),
               ("intervening_force_s", "mean time above 30 N, s"))


@dc.dataclass(frozen=True)
class Axis:
    name: str
    values: tuple

    @property
    def kind(self) -> str:
        return self.name.split(".", 1)[0] if self.name.split(".", 1)[0] in ("population", "scenes") else "scenario"

    @property
    def short(self) -> str:
        return self.name.rsplit(".", 2)[-2] + "." + self.name.rsplit(".", 1)[-1] if self.kind == "population" \
            else self.name.rsplit(".", 1)[-1]


def parse_axis(text: str, option: str) -> Axis:
    """``NAME=v1,v2,...`` as an Axis; ValueError naming the option if bad."""
    name, sep, values = text.partition("=")
    try:
        numbers = tuple(float(v) for v in values.split(",") if v.strip())
    except ValueError:
        numbers = ()
    if not sep or not name.strip() or not numbers:
        raise ValueError(f"{option}: expected NAME=v1,v2,... (e.g. controller.arbiter.delta_thr=20,30,40), got {text!r}")
    if len(set(numbers)) != len(numbers):
        raise ValueError(f"{option}: the values must differ, got {values!r}")
    return Axis(name.strip(), numbers)


def check_axis(axis: Axis, option: str, population, scenes: str) -> None:
    """ValueError naming the option if the axis cannot be set."""
    for value in axis.values:
        try:
            if axis.kind == "population":
                if population is None:
                    raise ValueError("a population axis needs --population")
                field, hyper = axis.name[len("population."):].rsplit(".", 1)
                if field not in population.fields:
                    raise ValueError(f"{field} is not a parameter of the population "
                                     f"(its parameters: {', '.join(population.fields)})")
                p = population.parameter(field)
                if hyper not in p.args or p.kind in ("choice",):
                    raise ValueError(f"{hyper!r} is not a number of its {p.kind} distribution "
                                     f"({', '.join(p.args)})")
                check_parameter(population.path or population.name, p.with_args(**{hyper: value}))
            elif axis.kind == "scenes":
                scene_options(scenes, {axis.name[len("scenes."):]: value})
            else:
                scenario = Scenario()
                apply_overrides(scenario, {axis.name: value})
                validate(scenario, "--set", check_reach=False)
        except (ValueError, ScenarioError, PopulationError) as e:
            raise ValueError(f"{option} {axis.name}={value:g}: {e}") from None


@dc.dataclass
class Cell:
    i: int
    j: int
    x: float
    y: float
    folder: Path
    population: object = None
    scene_options: dict = dc.field(default_factory=dict)
    overrides: dict = dc.field(default_factory=dict)


def _cells(x: Axis, y: Axis, out: Path, population, scene_options: dict, overrides: dict) -> list:
    cells = []
    for i, xv in enumerate(x.values):
        for j, yv in enumerate(y.values):
            cell = Cell(i, j, xv, yv, out / "cells" / f"x{i}_y{j}", population, dict(scene_options), dict(overrides))
            for axis, value in ((x, xv), (y, yv)):
                if axis.kind == "population":
                    field, hyper = axis.name[len("population."):].rsplit(".", 1)
                    cell.population = cell.population.replaced(field, **{hyper: value})
                elif axis.kind == "scenes":
                    cell.scene_options[axis.name[len("scenes."):]] = value
                else:
                    cell.overrides[axis.name] = value
            cells.append(cell)
    return cells


def _prepare(cell: Cell, configurations, trials: int, seed: int, scenes: str, drawn: DrawnScenes,
             duration_s) -> list:
    """Write the cell's scenario files (its people drawn, its overrides in);
    the jobs it still lacks."""
    fields = tuple(cell.population.fields) if cell.population is not None else ()
    results = cell.folder / "results.csv"
    (cell.folder / "scenarios").mkdir(parents=True, exist_ok=True)
    done = {(r["trial"], r["policy"]) for r in read_rows(results)}
    jobs = []
    for scene in drawn.first(trials, seed, scenes, cell.scene_options or None):
        todo = [c for c in configurations if (scene.name, c) not in done]
        if not todo:
            continue
        scenario = copy.deepcopy(scene)
        before, after = split_for_draws(cell.overrides, cell.population)  # none replaces a drawn person
        apply_overrides(scenario, before)
        if cell.population is not None:
            apply_human(scenario, draw_human(cell.population, scenario.simulation.seed))
        apply_overrides(scenario, after)
        path = cell.folder / "scenarios" / f"{scenario.name}.yaml"
        save_scenario(scenario, path)
        jobs += [(results, StudyTrial(str(path), c, duration_s, record_fields=fields, loaded=scenario))
                 for c in todo]
    return jobs


def _difference(table: dict, a: str, b: str) -> dict:
    paired = table["paired"][f"{b} - {a}"]
    out = {"trials": paired["trials"]}
    for key, _ in DIFFERENCES:
        mean, (low, high) = paired[key]["mean"], paired[key]["ci95"]
        out[key] = {"mean": mean, "ci95": [low, high],
                    "contains_zero": bool(low is None or low <= 0.0 <= high)}
    return out


def run_sweep(x: Axis, y: Axis, configurations, trials: int, seed: int, out_dir, scenes: str = "paper",
              population=None, overrides: dict | None = None, resume: bool = False,
              executor: str | Executor = "local", scheduler: str | None = None, workers: int | None = None,
              client=None, progress: bool = True, duration_s: float | None = None) -> dict:
    """A sweep (see the module doc); returns sweep.json's content."""
    if len(configurations) != 2:
        raise ValueError(f"--configurations: give two (A,B: the map shows B - A), got {list(configurations)}")
    if x.name == y.name:
        raise ValueError(f"--x and --y: two different parameters, got {x.name} twice")
    if population is not None and not isinstance(population, Population):
        population = load_population(population)
    for axis, option in ((x, "--x"), (y, "--y")):
        check_axis(axis, option, population, scenes)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = {"x": {"name": x.name, "values": list(x.values)}, "y": {"name": y.name, "values": list(y.values)},
            "configurations": list(configurations), "trials": trials, "seed": seed, "scenes": scenes,
            "duration_s": duration_s, "overrides": dict(overrides or {}),
            "population": None if population is None else {"name": population.name, "digest": population.digest()}}
    spec_path = out / "sweep_spec.json"
    if spec_path.exists():
        if not resume:
            raise ValueError(f"{spec_path} exists: pass --resume to finish that sweep, or choose another --out")
        if json.loads(spec_path.read_text()) != json.loads(json.dumps(spec)):
            raise ValueError(f"{spec_path}: this folder holds another sweep; use another --out or the same options")
    spec_path.write_text(json.dumps(spec, indent=2) + "\n")
    cells = _cells(x, y, out, population, {}, dict(overrides or {}))
    start = time.perf_counter()
    jobs, drawn = [], DrawnScenes()
    for cell in cells:
        jobs += _prepare(cell, configurations, trials, seed, scenes, drawn, duration_s)
        (cell.folder / "study.json").write_text(json.dumps(
            {"trials": trials, "seed": seed, "policies": list(configurations), "scenes": scenes,
             "scene_options": cell.scene_options, "overrides": {k: v for k, v in cell.overrides.items()},
             "x": {x.name: cell.x}, "y": {y.name: cell.y}}, indent=2) + "\n")
    with executor_for(executor, workers, scheduler, client) as pool:
        run_study_trials(pool, jobs, progress, "sweep")
    a, b = configurations
    rows = []
    for cell in cells:
        table = make_table(cell.folder / "results.csv", list(configurations))
        (cell.folder / "table.json").write_text(json.dumps(table, indent=2) + "\n")
        (cell.folder / "table.md").write_text(table_markdown(table))
        rows.append({"i": cell.i, "j": cell.j, "x": cell.x, "y": cell.y, "folder": str(cell.folder.relative_to(out)),
                     "means": {c: {k: table["policies"][c][k] for k in ("collision_free_rate", "peak_human_force_N_mean",
                                                                        "intervening_force_s_mean", "failed")}
                               for c in configurations},
                     "difference": _difference(table, a, b)})
    report = {**spec, "difference": f"{b} - {a}", "cells": rows, "wall_time_s": time.perf_counter() - start,
              "trials_run": len(jobs)}
    (out / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    _write_csv(report, out / "sweep.csv")
    plot_sweep(report, out)
    return report


def _write_csv(report: dict, path: Path) -> None:
    a, b = report["configurations"]
    columns = ["x_name", "x", "y_name", "y", "trials"]
    for key, _ in DIFFERENCES:
        columns += [f"{key}_difference", f"{key}_ci_low", f"{key}_ci_high", f"{key}_contains_zero"]
    for c in (a, b):
        columns += [f"{c}_collision_free_rate", f"{c}_peak_human_force_N_mean", f"{c}_intervening_force_s_mean"]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        for cell in report["cells"]:
            d = cell["difference"]
            row = {"x_name": report["x"]["name"], "x": cell["x"], "y_name": report["y"]["name"], "y": cell["y"],
                   "trials": d["trials"]}
            for key, _ in DIFFERENCES:
                row.update({f"{key}_difference": d[key]["mean"], f"{key}_ci_low": d[key]["ci95"][0],
                            f"{key}_ci_high": d[key]["ci95"][1], f"{key}_contains_zero": d[key]["contains_zero"]})
            for c in (a, b):
                row.update({f"{c}_{k}": cell["means"][c][k] for k in ("collision_free_rate", "peak_human_force_N_mean",
                                                                      "intervening_force_s_mean")})
            writer.writerow(row)


def load_sweep(out_dir) -> dict:
    """A finished sweep's sweep.json."""
    return json.loads(Path(out_dir, "sweep.json").read_text())


def plot_sweep(report: dict, out_dir=None, name: str = "sweep"):
    """The heat maps of a sweep (one per metric of :data:`DIFFERENCES`): the
    paired difference's mean in colour, its mean and 95 % interval written
    in each cell, a cell whose interval contains zero hatched. Written as
    ``name.png/pdf`` in ``out_dir`` if given; returns the figure's paths, or
    the figure without ``out_dir``."""
    plt = pyplot(files=out_dir is not None)
    xs, ys = report["x"]["values"], report["y"]["values"]
    fig, axes = plt.subplots(1, len(DIFFERENCES), figsize=(5.2 * len(DIFFERENCES), 4.4))
    for ax, (key, label) in zip(np.atleast_1d(axes), DIFFERENCES):
        grid = np.full((len(ys), len(xs)), np.nan)
        for cell in report["cells"]:
            mean = cell["difference"][key]["mean"]
            grid[cell["j"], cell["i"]] = np.nan if mean is None else mean
        bound = np.nanmax(np.abs(grid)) if np.isfinite(grid).any() else 1.0
        image = ax.imshow(grid, origin="lower", cmap="RdBu_r", vmin=-(bound or 1.0), vmax=bound or 1.0, aspect="auto")
        fig.colorbar(image, ax=ax, fraction=0.046)
        for cell in report["cells"]:
            d = cell["difference"][key]
            if d["mean"] is None:
                continue
            digits = 2 if key != "peak_human_force_N" else 1
            ax.text(cell["i"], cell["j"], f"{d['mean']:.{digits}f}\n[{d['ci95'][0]:.{digits}f}, {d['ci95'][1]:.{digits}f}]",
                    ha="center", va="center", fontsize=7)
            if d["contains_zero"]:
                ax.add_patch(plt.Rectangle((cell["i"] - 0.5, cell["j"] - 0.5), 1, 1, fill=False, hatch="///",
                                       edgecolor="grey", lw=0))
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        ax.set_xlabel(report["x"]["name"], fontsize=8)
        ax.set_ylabel(report["y"]["name"], fontsize=8)
        ax.set_title(f"{report['difference']}: {label}", fontsize=9)
    fig.suptitle(f"paired difference, {report['trials']} trials a cell, seed {report['seed']} "
                 f"(hatched: the 95 % interval contains 0)", fontsize=9)
    fig.tight_layout()
    if out_dir is None:
        return fig
    return save_figure(fig, Path(out_dir), name)
