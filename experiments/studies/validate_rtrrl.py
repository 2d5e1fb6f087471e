"""The agent against the RTRRL paper's own table (Lemmel & Grosu, AAAI-25, appendix Table 2): RTRRL from scratch
on CartPole-v1 with positions only and on bsuite's MemoryChain, each (cell, task) over seeds, in the paper's
protocol, beside the paper's numbers (docs/rtrrl-table.md).

    python experiments/studies/validate_rtrrl.py --out experiments/studies/archive/2026-12-24_rtrrl-paper-table

Protocol (the paper's Table 1 and its code, FranzKnut/RTRRL-AAAI25): 32 units, Adam 1e-3 on actor and critic,
γ 0.99, λ 0.99, η_H 1e-5, batch 1, one update per step, the "Meta-RL" input [o_t, a_{t−1}, r_{t−1}]
(`--no-meta-rl`: o_t alone); an evaluation every 100,000 steps runs 10 copies of the task for 1,000 steps with
sampled actions and scores the mean first-episode return (`rtrrl.train.jitted.evaluate`); a run's result is its
best evaluation within --steps (5 million); it stops early once the best reaches the task's maximum return (it
cannot improve: `--no-stop-at-max` runs on). The paper also stops a run after 20 evaluations without a better
one (its patience; `--patience 20` here): the table gives that result too, read off the same runs (the best up
to the evaluation where the patience would have ended the run). A cell's number is the median ± standard
deviation (numpy's, ddof 0) of its seeds' results. Not the paper's: no gradient clip by
default (its Table 1 lists 1.0; its code's default is none; `--clip 1.0` measures it, docs/rtrrl-table.md), and,
this project's agent, separate recurrent actor and critic (the paper's share one RNN).

OUT/settings.json holds the settings, OUT/runs/TASK/CELL_SEED.json each finished run (a killed study resumes
there; an unfinished run resumes from OUT/runs/TASK/CELL_SEED.npz, its last evaluation), OUT/validate_rtrrl.json
and .md the table, OUT/learning_curves.png the evaluations against the steps (median over the seeds).
Every run is one worker process pinned to a core of its own (`--jobs` side by side).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.common import pinned_pool

#: Cell name → (rtrrl.cells kind, options).
CELLS = {"rflo-ctrnn": ("ctrnn", {"rule": "rflo"}), "rtrl-ctrnn": ("ctrnn", {"rule": "rtrl"}), "lru": ("lru", {}),
         "lrcssm": ("lrcssm", {})}


@dataclass(frozen=True)
class StudyTask:
    label: str  # the paper's name of the task (its Table 2)
    max_return: float
    fmt: str  # of its returns in the table
    env: str  # "cartpole" (positions only) or "memorychain"
    memory_length: int = 0

    def make(self, meta_rl: bool):
        from rtrrl.envs.cartpole import CartPole
        from rtrrl.envs.functional import PreviousActionReward
        from rtrrl.envs.memory_chain import MemoryChain

        env = {"cartpole": lambda: CartPole(positions_only=True),
               "memorychain": lambda: MemoryChain(self.memory_length)}[self.env]()
        return PreviousActionReward(env) if meta_rl else env


TASKS = {"cartpole-pos": StudyTask("CartPole-pos", 500.0, ".1f", "cartpole"),
         **{f"memorychain-{n}": StudyTask(f"MemoryChain-{n}", 1.0, ".2f", "memorychain", n) for n in (4, 8, 16)}}
#: The paper's Table 2 (median ± std of 5 runs' best evaluations); "linear" is its linear TD(λ) without an RNN.
PAPER = {
    "cartpole-pos": {"rflo-ctrnn": (500.00, 163.17), "rtrl-ctrnn": (178.57, 93.04), "linear": (57.47, 1.38)},
    "memorychain-4": {"rflo-ctrnn": (1.00, 0.00), "rtrl-ctrnn": (1.00, 0.11), "linear": (0.07, 0.01)},
    "memorychain-8": {"rflo-ctrnn": (1.00, 0.00), "rtrl-ctrnn": (0.90, 0.25), "linear": (0.07, 0.02)},
    "memorychain-16": {"rflo-ctrnn": (1.00, 0.00), "rtrl-ctrnn": (0.61, 0.27), "linear": (0.12, 0.04)},
}
#: The issue's bars: CartPole-pos RFLO CT-RNN median ≥ 475; MemoryChain-4 every cell ≥ 0.9.
BARS = {("cartpole-pos", "rflo-ctrnn"): 475.0, **{("memorychain-4", c): 0.9 for c in CELLS}}


@dataclass(frozen=True)
class Settings:
    steps: int = 5_000_000
    eval_every: int = 100_000
    chunk: int = 10_000
    patience: int | None = None
    stop_at_max: bool = True
    eval_envs: int = 10
    eval_steps: int = 1000
    hidden: int = 32
    lr: float = 1e-3
    gamma: float = 0.99
    lam: float = 0.99
    entropy: float = 1e-5
    clip: float | None = None
    meta_rl: bool = True


def make_agent(cell: str, env, settings: Settings):
    from rtrrl.agent import Agent, AgentConfig
    from rtrrl.optim import Optimizer, Schedule

    kind, options = CELLS[cell]
    adam = Optimizer(Schedule(settings.lr), adam=True, clip=settings.clip)
    config = AgentConfig(gamma=settings.gamma, lambda_actor=settings.lam, lambda_critic=settings.lam,
                         actor_optimizer=adam, critic_optimizer=adam, entropy=settings.entropy, penalty=0.0)
    return Agent.for_space(env.obs_size, env.action_space, cell=kind, hidden_size=settings.hidden, config=config,
                           **options)


def run_file(out: Path, task: str, cell: str, seed: int) -> Path:
    return out / "runs" / task / f"{cell}_{seed}.json"


def run_one(out: Path, task: str, cell: str, seed: int, settings: Settings) -> dict:
    """One (task, cell, seed) run, resumed from its checkpoint if one is there; its result file is written last."""
    import jax

    from rtrrl.train.jitted import Runner, train

    path = run_file(out, task, cell, seed)
    if path.exists():
        return json.loads(path.read_text())
    path.parent.mkdir(parents=True, exist_ok=True)
    env = TASKS[task].make(settings.meta_rl)
    agent = make_agent(cell, env, settings)
    runner = Runner(agent, env, settings.chunk, settings.eval_envs, settings.eval_steps)
    checkpoint = path.with_suffix(".npz")
    target = TASKS[task].max_return if settings.stop_at_max else None
    _, history = train(runner, agent.init(jax.random.PRNGKey(seed)), seed, steps=settings.steps,
                       eval_every=settings.eval_every, patience=settings.patience, target=target,
                       checkpoint=checkpoint)
    result = {"task": task, "cell": cell, "seed": seed, **history.to_json()}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result))
    tmp.replace(path)
    checkpoint.unlink(missing_ok=True)
    return result


#: The paper's early stopping: evaluations without a better one.
PAPER_PATIENCE = 20


def best_under_patience(evals: list[dict], patience: int = PAPER_PATIENCE) -> tuple[float, int]:
    """(best score, steps run) had the run stopped after `patience` evaluations without a better one."""
    best, since = -np.inf, 0
    for e in evals:
        if e["score"] > best:
            best, since = e["score"], 0
        else:
            since += 1
            if since >= patience:
                return best, e["steps"]
    return best, evals[-1]["steps"]


def summarise(results: list[dict], tasks: list[str], cells: list[str]) -> list[dict]:
    """Per (task, cell): the seeds' best evaluations, their median and std, the paper's number, the steps the runs
    took, their wall times; plus the stricter numbers (the mean return over every episode of the best-scoring
    and of the last evaluation)."""
    rows = []
    for task in tasks:
        for cell in cells:
            runs = sorted((r for r in results if r["task"] == task and r["cell"] == cell), key=lambda r: r["seed"])
            if not runs:
                continue
            best = np.array([r["best"] for r in runs])
            patient = [best_under_patience(r["evals"]) for r in runs]
            at_best = [max(r["evals"], key=lambda e: e["score"]) for r in runs]
            rows.append({
                "task": task, "cell": cell, "seeds": [r["seed"] for r in runs], "best": best.tolist(),
                "median": float(np.median(best)), "std": float(np.std(best)), "paper": PAPER[task].get(cell),
                "bar": BARS.get((task, cell)), "best_steps": [r["best_steps"] for r in runs],
                "steps": [r["steps"] for r in runs], "stopped": [r["stopped"] for r in runs],
                "seconds": [r["seconds"] for r in runs], "compile_seconds": [r["compile_seconds"] for r in runs],
                "mean_return_at_best": [e["mean_return"] for e in at_best],
                "mean_return_last": [r["evals"][-1]["mean_return"] for r in runs],
                "skipped": [sum(c["skipped"] for c in r["chunks"]) for r in runs],
                "best_under_patience": [b for b, _ in patient], "steps_under_patience": [t for _, t in patient],
                "median_under_patience": float(np.median([b for b, _ in patient])),
                "std_under_patience": float(np.std([b for b, _ in patient])),
            })
    return rows


def table(rows: list[dict]) -> str:
    def paper(row):
        p = row["paper"]
        return "—" if p is None else f"{p[0]:.2f} ± {p[1]:.2f}"

    def verdict(row):
        target = row["bar"] if row["bar"] is not None else (row["paper"][0] if row["paper"] else None)
        if target is None:
            return ""
        return "meets" if row["median"] >= target - 1e-9 else f"**short of {target:g}**"

    lines = ["| task | cell | ours: median ± std | paper | bar met? | per seed | steps to the best (M) | "
             "steps run (M) | with the paper's patience: median ± std (steps run, M) | "
             "mean return over all episodes: at the best / last eval | wall per run (min) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        fmt = TASKS[r["task"]].fmt
        lines.append(
            f"| {TASKS[r['task']].label} | {r['cell']} | {r['median']:{fmt}} ± {r['std']:{fmt}} | {paper(r)} | "
            f"{verdict(r)} | {', '.join(f'{b:{fmt}}' for b in r['best'])} | "
            f"{', '.join(f'{s / 1e6:.1f}' for s in r['best_steps'])} | "
            f"{', '.join(f'{s / 1e6:.1f}' for s in r['steps'])} | "
            f"{r['median_under_patience']:{fmt}} ± {r['std_under_patience']:{fmt}} "
            f"({', '.join(f'{s / 1e6:.1f}' for s in r['steps_under_patience'])}) | "
            f"{np.median(r['mean_return_at_best']):{fmt}} / {np.median(r['mean_return_last']):{fmt}} | "
            f"{np.median(r['seconds']) / 60:.1f} [{min(r['seconds']) / 60:.1f}, {max(r['seconds']) / 60:.1f}] |")
    linear = [f"{TASKS[t].label} {PAPER[t]['linear'][0]:.2f} ± {PAPER[t]['linear'][1]:.2f}"
              for t in dict.fromkeys(r["task"] for r in rows)]
    lines.append(f"\nThe paper's linear TD(λ) (no RNN): {'; '.join(linear)}. Medians of the mean returns and of the "
                 "wall times are over the seeds; [min, max] of the wall times; compilation not included.")
    return "\n".join(lines)


def _median_curve(runs: list[dict], key: str, value: str) -> tuple[list[float], np.ndarray]:
    """Steps (millions) and the median over the runs of `value` in their `key` records; a run that stopped at the
    task's maximum holds its last value (its best cannot change), one stopped otherwise drops out."""
    longest = max(len(r[key]) for r in runs)
    interval = runs[0][key][0]["steps"]
    padded = []
    for r in runs:
        values = [np.nan if e[value] is None else e[value] for e in r[key]]
        fill = values[-1] if r["stopped"] == "target" else np.nan
        padded.append(values + [fill] * (longest - len(values)))
    return [(k + 1) * interval / 1e6 for k in range(longest)], np.nanmedian(np.array(padded, float), axis=0)


def plot(results: list[dict], tasks: list[str], cells: list[str], path: Path) -> None:
    """Per task: the evaluations (top) and the training episodes' mean return per chunk (bottom) against the steps,
    each seed faint and the median over the seeds bold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in tasks if any(r["task"] == t for r in results)]
    fig, axes = plt.subplots(2, len(tasks), figsize=(4.8 * len(tasks), 6.4), squeeze=False)
    for column, task in enumerate(tasks):
        for i, cell in enumerate(cells):
            runs = [r for r in results if r["task"] == task and r["cell"] == cell]
            if not runs:
                continue
            for row, (key, value) in enumerate((("evals", "score"), ("chunks", "mean_return"))):
                ax = axes[row][column]
                for r in runs:
                    ax.plot([e["steps"] / 1e6 for e in r[key]],
                            [np.nan if e[value] is None else e[value] for e in r[key]],
                            color=f"C{i}", alpha=0.25, lw=0.8)
                steps, median = _median_curve(runs, key, value)
                ax.plot(steps, median, color=f"C{i}", lw=2, marker="o" if len(steps) < 30 else None, ms=3,
                        label=cell)
        axes[0][column].set(title=TASKS[task].label, ylabel="evaluation: first-episode return\n(10 copies, sampled)")
        axes[1][column].set(xlabel="environment steps (millions)", ylabel="training episodes' mean return")
        for ax in axes[:, column]:
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    d = Settings()
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--cells", nargs="+", choices=list(CELLS), default=list(CELLS))
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=["cartpole-pos", "memorychain-4"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--jobs", type=int, default=2, help="runs side by side, one core each")
    parser.add_argument("--steps", type=int, default=d.steps, help="the most environment steps of a run")
    parser.add_argument("--eval-every", type=int, default=d.eval_every)
    parser.add_argument("--chunk", type=int, default=d.chunk, help="steps per jitted scan (training summaries)")
    parser.add_argument("--patience", type=int, default=d.patience,
                        help="stop after this many evaluations without a better one (default, 0: never)")
    parser.add_argument("--no-stop-at-max", dest="stop_at_max", action="store_false",
                        help="run on after the best evaluation reached the task's maximum return")
    parser.add_argument("--eval-envs", type=int, default=d.eval_envs)
    parser.add_argument("--eval-steps", type=int, default=d.eval_steps)
    parser.add_argument("--hidden", type=int, default=d.hidden)
    parser.add_argument("--lr", type=float, default=d.lr, help="Adam's step size, actor and critic")
    parser.add_argument("--gamma", type=float, default=d.gamma)
    parser.add_argument("--lam", "--lambda", type=float, default=d.lam, help="λ of both eligibility traces")
    parser.add_argument("--entropy", type=float, default=d.entropy, help="η_H")
    parser.add_argument("--clip", type=float, default=d.clip, help="global-norm clip of each update (none: off)")
    parser.add_argument("--no-meta-rl", dest="meta_rl", action="store_false",
                        help="observe o_t alone, not [o_t, a_{t−1}, r_{t−1}]")
    return parser


def parse_args(argv=None) -> argparse.Namespace:
    parser = build_parser()
    args = parser.parse_args(argv)
    fields = Settings.__dataclass_fields__
    args.settings = Settings(**{k: v for k, v in vars(args).items() if k in fields})
    if args.patience == 0:
        args.settings = Settings(**{**asdict(args.settings), "patience": None})
    s = args.settings
    if s.eval_every % s.chunk or s.steps % s.eval_every:
        parser.error(f"--steps ({s.steps}) must be a multiple of --eval-every ({s.eval_every}), and that of --chunk "
                     f"({s.chunk})")
    return args


def main(argv=None):
    from experiments.studies.study_folder import check_resumable

    args = parse_args(argv)
    check_resumable(args.out, asdict(args.settings))
    started = time.perf_counter()
    jobs = [(t, c, s) for t in args.tasks for c in args.cells for s in args.seeds]
    todo = [j for j in jobs if not run_file(args.out, *j).exists()]
    results = [json.loads(run_file(args.out, *j).read_text()) for j in jobs if j not in todo]
    with pinned_pool(min(args.jobs, max(len(todo), 1))) as pool:
        futures = {pool.submit(run_one, args.out, *j, args.settings): j for j in todo}
        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc="runs", unit="run")
        from concurrent.futures import as_completed

        for future in as_completed(futures):
            r = future.result()
            results.append(r)
            bar.update()
            tqdm.write(f"{r['task']} {r['cell']} seed {r['seed']}: best {r['best']:.2f} at {r['best_steps']:,} steps "
                       f"({r['stopped']} after {r['steps']:,}; {r['seconds'] / 60:.1f} min)")
        bar.close()
    rows = summarise(results, args.tasks, args.cells)
    text = table(rows)
    wall = time.perf_counter() - started
    (args.out / "validate_rtrrl.json").write_text(json.dumps(
        {"settings": asdict(args.settings), "rows": rows, "wall_seconds_this_invocation": wall}, indent=1))
    (args.out / "validate_rtrrl.md").write_text(text + "\n")
    plot(results, args.tasks, args.cells, args.out / "learning_curves.png")
    print(text)
    print(f"wall time of this invocation {wall / 60:.1f} min ({len(todo)} runs, {args.jobs} jobs)")


if __name__ == "__main__":
    main()
