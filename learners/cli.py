"""The learner commands of `ma-offline`: learners, train, evaluate, compare-gridworld, sweep, demo."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

console = Console()


def _default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def register_commands(app: typer.Typer) -> None:
    """Add the learner commands to the `ma-offline` app."""

    @app.command("learners")
    def list_learners() -> None:
        """List the learners (built-in, registered and from installed packages' entry points)."""
        import learners

        table = Table(title="learners")
        table.add_column("name")
        table.add_column("from")
        for name, source in sorted(learners.available().items()):
            table.add_row(name, source)
        console.print(table)

    @app.command()
    def train(
        learner: Annotated[str, typer.Argument(help="Learner name (see `ma-offline learners`).")],
        dataset_id: Annotated[str, typer.Argument(help="Dataset ID, e.g. cliffnav/random-1000-v0.")],
        out: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option(help="Run folder: config.json, progress.csv, checkpoint.pt (default: runs/LEARNER/DATASET/seedS[-SETTINGS])."),
        ] = None,
        preset: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(
                help="Hyperparameter preset of the continuous-action learners: 'paper' (the release's) or 'cpu' (256-wide, batch 256)."
            ),
        ] = None,
        config_file: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option(
                "--config", help='JSON file: {"preset": ..., "train": {...}, "hyperparameters": {...}}; a run\'s config.json works.'
            ),
        ] = None,
        steps: Annotated[Optional[int], typer.Option(help="Gradient updates (default 3000, or the preset's).")] = None,  # noqa: UP045
        batch_size: Annotated[Optional[int], typer.Option(help="Transitions per update (default 128, or the preset's).")] = None,  # noqa: UP045
        eval_every: Annotated[Optional[int], typer.Option(help="Updates between evaluations (default 250, or the preset's).")] = None,  # noqa: UP045
        eval_episodes: Annotated[Optional[int], typer.Option(help="Evaluation episodes (default 10).")] = None,  # noqa: UP045
        controls: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(help="The learner's controls (CAST-BCQ: vae_mode, joint_greedy): 'final' evaluations (default), 'all' or 'off'."),
        ] = None,
        seed: Annotated[int, typer.Option(help="Learner and sampler seed.")] = 0,
        dataset_seed: Annotated[Optional[int], typer.Option(help="Dataset seed variant.")] = None,  # noqa: UP045
        root: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option(help="Minari datasets folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)."),
        ] = None,
        hyper: Annotated[Optional[str], typer.Option(help="Hyperparameters as JSON, e.g. '{\"csaa\": false}'.")] = None,  # noqa: UP045
        resume: Annotated[bool, typer.Option(help="Continue from the run folder's checkpoint.")] = True,
    ) -> None:
        """Train one learner on one dataset, evaluating periodically; resumes an interrupted run.

        Settings apply in this order, later ones winning: the defaults, the
        preset, the --config file, then --hyper and the options given here.
        """
        import torch

        import learners
        import ma_offline_envs
        from learners.common.memory import keep_freed_memory

        torch.set_num_threads(1)
        keep_freed_memory()  # a training process: reuse freed tensors instead of faulting them in again
        try:
            flags = {"steps": steps, "batch_size": batch_size, "eval_every": eval_every, "eval_episodes": eval_episodes}
            flags["controls"] = controls
            check_count("--seed", seed, 0)
            settings = resolve_run_settings(preset, config_file, hyper, {k: v for k, v in flags.items() if v is not None})
            dataset = ma_offline_envs.load_dataset(dataset_id, seed=dataset_seed, root=root)
            preset_kw = {"preset": settings["preset"]} if settings["preset"] else {}
            spec = learners.LearnerSpec.from_dataset(dataset)
            model = learners.make(learner, spec, seed=seed, **preset_kw, **settings["hyperparameters"])
            config = learners.TrainConfig(**settings["train"], seed=seed)
        except (KeyError, ValueError, TypeError, OSError) as err:
            console.print(f"[bold red]error:[/] {err}")
            raise typer.Exit(1) from None
        run_config = {"preset": settings["preset"], "hyperparameters": settings["hyperparameters"]}
        out = out if out is not None else default_run_dir(learner, dataset.dataset_id, seed, settings)
        from learners.common.training import CHECKPOINT

        if resume and (out / CHECKPOINT).exists():
            console.print(f"resuming {out} from its checkpoint{logged_step(out)} (--no-resume starts it over)")
        history = learners.train(
            model, dataset, config, learner_name=learner, out_dir=out, resume=resume, progress=True, run_config=run_config
        )
        last = history[-1]
        summary = f"return {last['return_mean']:.2f} +- {last['return_std']:.2f}"
        if not math.isnan(last["success_rate"]):  # tasks without a goal (MuJoCo locomotion) report none
            summary += f", success {last['success_rate']:.2f}"
        console.print(f"step {last['step']}: {summary}; logs in {out}")

    @app.command()
    def create(
        env_id: Annotated[str, typer.Argument(help="PettingZoo ID (e.g. ma_offline_envs/cliff_nav-v0) or 'module:callable'.")],
        dataset_id: Annotated[str, typer.Option("--id", help="The new dataset's ID, namespace/name-vN.")],
        episodes: Annotated[int, typer.Option(help="Episodes to record.")],
        policy: Annotated[str, typer.Option(help="'random' or a run folder of `ma-offline train` (its trained learner acts).")] = "random",
        env_kwarg: Annotated[
            Optional[list[str]],  # noqa: UP045
            typer.Option(help="Environment argument as KEY=VALUE (VALUE read as JSON if it parses); repeat."),
        ] = None,
        seed: Annotated[int, typer.Option(help="Recording seed (the same seed gives the same bytes).")] = 0,
        default_action: Annotated[
            Optional[list[str]],  # noqa: UP045
            typer.Option(help="An agent's 'do nothing' action as AGENT=VALUE (JSON: 0, [0.0, 0.0]); '*=VALUE' for every agent; repeat."),
        ] = None,
        team_reward: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(help="Team reward from unequal agent rewards: 'sum', 'mean' or an agent's name (each agent's is kept too)."),
        ] = None,
        root: Annotated[Optional[Path], typer.Option(help="Minari datasets folder.")] = None,  # noqa: UP045
        force: Annotated[bool, typer.Option(help="Replace a dataset of that ID.")] = False,
    ) -> None:
        """Record a dataset of your own: any PettingZoo environment, a random or a trained policy."""
        import learners
        import ma_offline_envs
        from ma_offline_envs.envs import parse_env_kwargs  # one KEY=VALUE rule for `create` and `import-vault`

        behavior = policy if policy == "random" else learners.load_run(Path(policy))
        dataset = ma_offline_envs.create_dataset(
            dataset_id,
            env_id,
            behavior,
            episodes=episodes,
            seed=seed,
            default_actions=parse_default_actions(default_action or []),
            team_reward=team_reward,
            env_kwargs=parse_env_kwargs(env_kwarg or []),
            root=root,
            overwrite=force,
        )
        console.print(f"[green]recorded[/] {dataset.dataset_id}: {dataset.num_episodes} episodes, {dataset.num_transitions} transitions")

    @app.command()
    def evaluate(
        run_dir: Annotated[Path, typer.Argument(help="Run folder (config.json + checkpoint.pt) of ma-offline train or sweep.")],
        episodes: Annotated[int, typer.Option(help="Episodes, reset with seeds --seed, --seed + 1, ...")] = 10,
        seed: Annotated[int, typer.Option(help="Seed of the first episode.")] = 0,
        video: Annotated[Optional[Path], typer.Option(help="Write the first episode as a video: .mp4 (H.264) or .gif.")] = None,  # noqa: UP045
        fps: Annotated[Optional[float], typer.Option(help="Video frames per second (default: the environment's render_fps).")] = None,  # noqa: UP045
        every: Annotated[int, typer.Option(help="Video: keep every K-th frame (the default fps is divided by K: real time).")] = 1,
        camera: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(help="MuJoCo video: a camera of the model (default: 'track', which follows the robot)."),
        ] = None,
        width: Annotated[Optional[int], typer.Option(help="MuJoCo video: frame width (default 320).")] = None,  # noqa: UP045
        height: Annotated[Optional[int], typer.Option(help="MuJoCo video: frame height (default 240).")] = None,  # noqa: UP045
        device: Annotated[Optional[str], typer.Option(help="Where the learner acts, e.g. cpu (default: as recorded).")] = None,  # noqa: UP045
        root: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option(help="Minari datasets folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)."),
        ] = None,
    ) -> None:
        """Load a run's learner and evaluate it in its environment over fixed seeds; optionally film the first episode."""
        import torch

        import learners

        torch.set_num_threads(1)
        for name, value, minimum in (("--episodes", episodes, 1), ("--seed", seed, 0), ("--every", every, 1)):
            check_count(name, value, minimum)
        if fps is not None and not fps > 0:
            raise ValueError(f"--fps must be positive, got {fps}")
        if device is not None:
            check_device(device)
        run = learners.read_run(run_dir, device=device, root=root, progress=True)
        options = {"fps": fps, "every": every, "camera": camera, "width": width, "height": height}
        options = {k: v for k, v in options.items() if v is not None}
        options["label"] = f"{run.learner_name}, step {run.step}"
        result = learners.evaluate(
            run.learner, run.env_id, episodes=episodes, seed=seed, env_kwargs=run.env_kwargs, record=video, record_options=options
        )
        summary = f"{run.learner_name} at step {run.step} on {run.env_id}: "
        summary += f"return {result.mean:.2f} +- {result.std:.2f} over {episodes} episodes"
        try:
            summary += f" (normalized {run.normalized_score(result.mean):.1f})"
        except ValueError:  # no reference scores
            pass
        if not math.isnan(result.success_rate):
            summary += f", success {result.success_rate:.2f}"
        console.print(summary)
        if video is not None:
            console.print(f"video of episode seed {seed}: {video}")

    @app.command("compare-gridworld")
    def compare_gridworld(
        out: Annotated[Path, typer.Option(help="Output folder (per-run folders, results.md/.csv, curves PNGs).")] = Path(
            "results/gridworld"
        ),
        seeds: Annotated[int, typer.Option(help="Runs per learner and part (dataset seeds for random-100).")] = 5,
        steps: Annotated[int, typer.Option(help="Gradient updates per run.")] = 2000,
        eval_every: Annotated[int, typer.Option(help="Evaluate every this many updates.")] = 200,
        eval_episodes: Annotated[int, typer.Option(help="Episodes per evaluation.")] = 5,
        workers: Annotated[int, typer.Option(help="Parallel processes (one thread each).")] = _default_workers(),
        videos: Annotated[
            bool, typer.Option(help="Also film each learner's first run on each part (video-*.gif beside the curves).")
        ] = False,
    ) -> None:
        """The paper's Figure 1 comparison: every learner and ablation, several seeds, curves and a table."""
        run_and_report(out, videos=videos, seeds=seeds, steps=steps, eval_every=eval_every, eval_episodes=eval_episodes, workers=workers)

    @app.command()
    def sweep(
        out: Annotated[Path, typer.Option(help="Output folder (runs/, results.md/.csv, curves PNGs, sweep.json).")] = Path(
            "results/mamujoco"
        ),
        learner: Annotated[Optional[list[str]], typer.Option(help="Learner (repeat); default: the five of Table 2.")] = None,  # noqa: UP045
        dataset: Annotated[Optional[list[str]], typer.Option(help="Dataset ID (repeat); default: the three medium-expert ones.")] = None,  # noqa: UP045
        seeds: Annotated[int, typer.Option(help="Seeds per learner and dataset.")] = 3,
        preset: Annotated[str, typer.Option(help="'cpu' (256-wide, batch 256) or 'paper' (the release's sizes, batch 1024).")] = "cpu",
        steps: Annotated[int, typer.Option(help="Updates per run (the release: 20000).")] = 5000,
        eval_every: Annotated[int, typer.Option(help="Updates between evaluations.")] = 1000,
        eval_episodes: Annotated[int, typer.Option(help="Episodes per evaluation.")] = 3,
        ablations: Annotated[bool, typer.Option(help="Also run the three CAST-BCQ ablations on the first dataset.")] = True,
        workers: Annotated[int, typer.Option(help="Parallel processes (one thread each).")] = _default_workers(),
        backend: Annotated[str, typer.Option(help="'local' (a process pool) or 'ray' (one Ray task per run).")] = "local",
        address: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(help="Ray cluster to join ('auto' after `ray start --head`); default: a local Ray instance."),
        ] = None,
        cpus_per_run: Annotated[float, typer.Option(help="Ray: CPUs one run reserves.")] = 1.0,
        gpus_per_run: Annotated[float, typer.Option(help="Ray: GPUs one run reserves.")] = 0.0,
        videos: Annotated[
            bool, typer.Option(help="Also film each learner's first seed on each dataset (video-*.mp4 beside the curves).")
        ] = False,
    ) -> None:
        """The paper's Table 2: learners x datasets x seeds, curves, raw and normalized tables; resumable."""
        from learners.experiments.runs import RunsFailed
        from learners.experiments.sweep import LEARNERS, MEDIUM_EXPERT, SweepConfig, SweepInterrupted, markdown_table, run_sweep

        datasets = tuple(dataset) if dataset else MEDIUM_EXPERT
        try:
            config = SweepConfig(
                learners=tuple(learner) if learner else tuple(LEARNERS),
                datasets=datasets,
                seeds=seeds,
                preset=preset,
                steps=steps,
                eval_every=eval_every,
                eval_episodes=eval_episodes,
                ablations_on=datasets[0] if ablations else None,
                workers=workers,
                backend=backend,
                ray_address=address,
                cpus_per_run=cpus_per_run,
                gpus_per_run=gpus_per_run,
            )
        except ValueError as err:
            console.print(f"[bold red]error:[/] {err}")
            raise typer.Exit(1) from None
        try:
            results = run_sweep(out, config, videos=videos)
        except RunsFailed as err:
            console.print(f"[bold red]error:[/] {escape(str(err))}; the finished runs' tables are in {out}", soft_wrap=True)
            raise typer.Exit(1) from None
        except SweepInterrupted as err:
            console.print(f"[bold red]error:[/] {escape(str(err))}", soft_wrap=True)
            raise typer.Exit(130) from None
        from rich.markdown import Markdown  # here, not at the top: `ma-offline --help` starts without it

        console.print(Markdown(markdown_table(results, config)))
        console.print(f"table: {out / 'results.md'}; curves: {out}/curves-*.png")

    @app.command()
    def demo(
        out: Annotated[Path, typer.Option(help="Folder for everything the demo writes.")] = Path("demo-output"),
        full: Annotated[
            bool, typer.Option(help="The full comparison: every learner and ablation on both parts, 5 seeds (about 20 CPU-minutes).")
        ] = False,
        steps: Annotated[Optional[int], typer.Option(help="Gradient updates per run (default 1000).")] = None,  # noqa: UP045
        seeds: Annotated[Optional[int], typer.Option(help="Runs per learner and part (default 3; --full: 5).")] = None,  # noqa: UP045
        workers: Annotated[int, typer.Option(help="Parallel processes.")] = _default_workers(),
    ) -> None:
        """The main job: build and show cliffnav/random-v0, render an episode, then the paper's point on 1000 random
        grid-world episodes: CAST-BCQ against centralized BCQ, I-BCQ and I-ICQ (about 3 minutes on 2 cores)."""
        from learners.experiments.gridworld import DEMO, FULL_DEMO
        from ma_offline_envs.cli import render, show

        settings = dict(FULL_DEMO if full else DEMO)
        settings |= {k: v for k, v in {"steps": steps, "seeds": seeds}.items() if v is not None}
        # the grid world and its greedy policies are deterministic: one evaluation episode decides; --full keeps three
        evaluation = {"eval_every": max(1, settings["steps"] // (10 if full else 4)), "eval_episodes": 3 if full else 1}
        show("cliffnav/random-v0", seed=None, root=None, build=True)
        render("cliffnav/random-v0", episode=None, pick="longest", out=out / "cliffnav-random-v0-longest-episode.png", seed=None, root=None)
        run_and_report(out / "gridworld", compact=not full, workers=workers, **settings, **evaluation)

    bench = typer.Typer(help="A pre-registered benchmark (PROTOCOL.md): run its cells into the results store, make its report.")
    app.add_typer(bench, name="bench", no_args_is_help=True)

    @bench.command("run")
    def bench_run(
        protocol: Annotated[Path, typer.Argument(help="The protocol file, e.g. examples/results/mamujoco/benchmark/PROTOCOL.md.")],
        store: Annotated[Optional[Path], typer.Option(help="The results store (default: store/ beside the protocol).")] = None,  # noqa: UP045
        scratch: Annotated[
            Optional[Path],  # noqa: UP045
            typer.Option(help="Run folders, resumed after a kill (default: runs/bench/NAME); never read by the report."),
        ] = None,
        workers: Annotated[int, typer.Option(help="Runs at a time, one single-thread process each.")] = 1,
        max_runs: Annotated[Optional[int], typer.Option(help="Stop after this many runs.")] = None,  # noqa: UP045
        dry_run: Annotated[
            bool,
            typer.Option(help="Only print the cells to run next, their projected core-hours and (with --deadline) when each would start."),
        ] = False,
        deadline: Annotated[
            Optional[str],  # noqa: UP045
            typer.Option(
                help="HH:MM (local; the next time the clock shows it) or an ISO date and time: start only the cells whose "
                "projected wall time ends by then; a cell that would not is passed over for a later, shorter one and left for the next run."
            ),
        ] = None,
    ) -> None:
        """Run the protocol's next cells (skipping those in the store), in its order; each finished run becomes a store file."""
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from learners.experiments import bench as benchmark

        spec = benchmark.read_protocol(protocol)
        store = store if store is not None else benchmark.default_store(protocol)
        if workers < 1 or (max_runs is not None and max_runs < 1):
            raise ValueError("--workers and --max-runs must be positive")
        by = benchmark.parse_deadline(deadline) if deadline is not None else None
        scratch = scratch if scratch is not None else benchmark.default_scratch(spec)
        if dry_run:
            for line in benchmark.dry_run_lines(spec, store, max_runs):
                typer.echo(line)
            if by is not None:
                for line in benchmark.deadline_lines(spec, store, scratch, workers, by):
                    typer.echo(line)
            return
        total = len(benchmark.pending_cells(spec, store)[:max_runs])
        failed, deferred, stored = [], [], 0
        columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
        with Progress(*columns, console=Console(stderr=True)) as bar:
            # said once even where no bar is drawn (a log file): what runs, and where a running cell's progress.csv grows
            until = f", none to end after {deadline}" if deadline is not None else ""
            bar.console.print(f"{total} runs to go, {workers} at a time, in the protocol's order{until}; run folders in {scratch}")
            task = bar.add_task(f"bench {spec.name}", total=total)
            for outcome in benchmark.run_benchmark(spec, store, scratch, workers, max_runs, deadline=by):
                cell = escape(outcome.cell.describe())
                if outcome.deferred is not None:
                    deferred.append(outcome)
                    bar.update(task, total=total - len(deferred))
                    continue
                if outcome.error is None:
                    stored += 1
                    bar.console.print(f"[green]stored[/] {cell}: {outcome.path}")
                else:
                    failed.append(f"{outcome.cell.describe()}: {outcome.error}")
                    bar.console.print(f"[red]failed[/] {cell}: {escape(outcome.error)} (traceback: its run folder's error.log)")
                bar.advance(task)
        if deferred:
            first = deferred[0]
            console.print(f"{len(deferred)} cells left for the next run; the first, {escape(first.cell.describe())}: {first.deferred}")
        if failed:
            console.print(
                f"[bold red]error:[/] {len(failed)} of {stored + len(failed)} runs failed: {escape('; '.join(failed))}", soft_wrap=True
            )
            raise typer.Exit(1)
        console.print(f"{stored} runs stored in {store}; `ma-offline bench report {protocol}` makes the report")

    @bench.command("status")
    def bench_status(
        protocol: Annotated[Path, typer.Argument(help="The protocol file, e.g. examples/results/mamujoco/benchmark/PROTOCOL.md.")],
        store: Annotated[Optional[Path], typer.Option(help="The results store (default: store/ beside the protocol).")] = None,  # noqa: UP045
        scratch: Annotated[Optional[Path], typer.Option(help="Run folders (default: runs/bench/NAME).")] = None,  # noqa: UP045
    ) -> None:
        """Where a (background) benchmark stands: cells stored, runs begun with their last step and return, the next cells."""
        from learners.experiments import bench as benchmark

        spec = benchmark.read_protocol(protocol)
        store = store if store is not None else benchmark.default_store(protocol)
        scratch = scratch if scratch is not None else benchmark.default_scratch(spec)
        for line in benchmark.status_lines(spec, store, scratch):
            typer.echo(line)

    @bench.command("rerun")
    def bench_rerun(
        protocol: Annotated[Path, typer.Argument(help="The protocol file, e.g. examples/results/mamujoco/benchmark/PROTOCOL.md.")],
        run: Annotated[Path, typer.Argument(help="A store file of its, e.g. store/mamujoco-hopper-3x1-medium-expert-v1/bc-seed0.json.")],
        scratch: Annotated[Optional[Path], typer.Option(help="Where the new run goes, in a new folder (default: runs/bench/NAME).")] = None,  # noqa: UP045
    ) -> None:
        """Train a stored run again from step 0 and compare every evaluated number with its store file; exit 1 where one differs."""
        from learners.experiments import bench as benchmark

        spec = benchmark.read_protocol(protocol)
        fresh, differences = benchmark.rerun(spec, run, scratch if scratch is not None else benchmark.default_scratch(spec), progress=True)
        plain = {"soft_wrap": True, "markup": False}
        if differences:
            shown = differences[:20] + ([f"... and {len(differences) - 20} more"] if len(differences) > 20 else [])
            console.print(f"the rerun ({fresh}) differs from {run} in {len(differences)} numbers:", *shown, sep="\n", **plain)
            for line in benchmark.host_difference(spec, benchmark.read_record(run), benchmark.read_record(fresh)):
                console.print(line, **plain)
            raise typer.Exit(1)
        rows = len(benchmark.read_record(fresh)["evaluations"])
        console.print(f"reproduced: the rerun ({fresh}) matches {run} in every number of its {rows} evaluations", **plain)

    @bench.command("report")
    def bench_report(
        protocol: Annotated[Path, typer.Argument(help="The protocol file, e.g. examples/results/mamujoco/benchmark/PROTOCOL.md.")],
        store: Annotated[Optional[Path], typer.Option(help="The results store (default: store/ beside the protocol).")] = None,  # noqa: UP045
        out: Annotated[Optional[Path], typer.Option(help="Report folder (default: the protocol's).")] = None,  # noqa: UP045
    ) -> None:
        """report.md, a performance profile and learning curves, from the verified store alone; INTERIM while cells are missing."""
        from learners.experiments import bench as benchmark

        spec = benchmark.read_protocol(protocol)
        store = store if store is not None else benchmark.default_store(protocol)
        path = benchmark.write_report(spec, store, out if out is not None else protocol.parent)
        console.print(f"report: {path}")


CONFIG_FILE_KEYS = {"preset", "train", "hyperparameters"}
# written into config.json by a run; ignored when read back
RUN_RECORD_KEYS = {"learner", "dataset", "learner_config", "run_identity", "extended_from_steps", "label"}


def logged_step(run_dir: Path) -> str:
    """The ' at step N' of the last evaluation in the run folder's progress.csv (written with each checkpoint); '' without one."""
    from learners.common.training import PROGRESS

    try:
        last = (run_dir / PROGRESS).read_text().strip().splitlines()[-1].split(",")[0]
    except (OSError, IndexError):
        return ""
    return f" at step {last}" if last.isdigit() else ""


def parse_default_actions(pairs: list[str]) -> dict | None:
    """AGENT=VALUE strings (VALUE as JSON: 0, [0.0, 0.0]) as `create_dataset`'s default_actions; None without any."""
    actions = {}
    for pair in pairs:
        agent, sep, value = pair.partition("=")
        try:
            actions[agent] = json.loads(value)
        except json.JSONDecodeError:
            sep = ""
        if not sep or not agent:
            raise ValueError(f"--default-action takes AGENT=VALUE with VALUE as JSON (e.g. walker_0=[0,0,0,0] or '*=0'), got {pair!r}")
    return actions or None


def default_run_dir(learner: str, dataset_id: str, seed: int, settings: dict) -> Path:
    """A folder of its own for every distinct command: learner, dataset (with its seed variant), seed, and settings.

    The step count and the evaluation settings are left out on purpose: a
    larger --steps extends the run in the same folder, and evaluating more often
    does not change what is trained. Any setting that does (preset,
    hyperparameters, batch size) adds a short hash of them, so two different
    trainings never share a folder.
    """
    import hashlib

    from learners.experiments.runs import slug

    train = {k: v for k, v in settings["train"].items() if k == "batch_size"}
    given = {"preset": settings["preset"], "hyperparameters": settings["hyperparameters"], "train": train}
    name = f"seed{seed}"
    if settings["preset"] or settings["hyperparameters"] or train:
        name += "-" + hashlib.sha256(json.dumps(given, sort_keys=True).encode()).hexdigest()[:8]
    return Path("runs") / slug(learner) / slug(dataset_id) / name


def resolve_run_settings(preset: str | None, config_file: Path | None, hyper: str | None, train_flags: dict[str, Any]) -> dict:
    """Preset, training settings and hyperparameters from, in rising priority: preset, config file, --hyper and flags."""
    from learners.common.config import TRAIN_PRESETS

    from_file: dict = {}
    if config_file is not None:
        from_file = json.loads(Path(config_file).read_text())
        if not isinstance(from_file, dict):
            raise ValueError(f"{config_file}: expected a JSON object")
        unknown = sorted(set(from_file) - CONFIG_FILE_KEYS - RUN_RECORD_KEYS)
        if unknown:
            raise ValueError(f"{config_file}: unknown keys {unknown}; expected {sorted(CONFIG_FILE_KEYS)}")
    chosen = preset if preset is not None else from_file.get("preset")
    if chosen is not None and chosen not in TRAIN_PRESETS:
        raise ValueError(f"unknown preset {chosen!r}; known: {', '.join(TRAIN_PRESETS)}")
    train = dict(TRAIN_PRESETS[chosen]) if chosen else {}
    file_train = dict(from_file.get("train", {}))
    file_train.pop("seed", None)  # the seed comes from --seed
    train |= file_train | train_flags
    hyperparameters = dict(from_file.get("hyperparameters", {})) | (json.loads(hyper) if hyper else {})
    check_settings(train, hyperparameters)
    return {"preset": chosen, "train": train, "hyperparameters": hyperparameters}


COUNTS = {"steps": 1, "batch_size": 1, "eval_every": 1, "eval_episodes": 1, "eval_seed": 0}  # training settings and their minimum


def check_count(name: str, value: Any, minimum: int = 1) -> None:
    """An integer (not a bool, nor a float such as 5.5) of at least `minimum`, else a ValueError that names the setting."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer of at least {minimum}, got {value!r}")


def check_device(device: Any) -> None:
    """A device that torch knows and this machine has ('auto', 'cpu', 'cuda', 'cuda:N', 'mps'), else a ValueError."""
    import torch

    if device == "auto":
        return
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise ValueError(f"device {device!r} is not a device: use 'auto', 'cpu', 'cuda' or 'cuda:N' ({err})") from None
    if parsed.type == "cuda" and (not torch.cuda.is_available() or (parsed.index or 0) >= torch.cuda.device_count()):
        raise ValueError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA device(s) torch can use; use 'cpu'")
    if parsed.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device {device!r}: MPS is not available on this machine; use 'cpu'")


def check_settings(train: dict[str, Any], hyperparameters: dict[str, Any]) -> None:
    """Training settings and the common hyperparameters, checked before anything is loaded or trained."""
    for name, minimum in COUNTS.items():
        if name in train:
            check_count(name, train[name], minimum)
    hidden = hyperparameters.get("hidden")
    if hidden is not None and (not isinstance(hidden, list) or not hidden):
        raise ValueError(f"hidden must be a list of layer widths (positive integers), got {hidden!r}")
    for width in hidden or []:
        check_count("hidden's widths", width)
    if "device" in hyperparameters:
        check_device(hyperparameters["device"])


def run_and_report(out: Path, videos: bool = False, compact: bool = False, **settings: Any) -> None:
    """Run a grid-world comparison and print its tables (`compact`: one short table per part, 80 columns) and files."""
    from learners.experiments.gridworld import ComparisonConfig, markdown_tables, planned_runs, run_comparison

    try:
        config = ComparisonConfig(**settings)
    except ValueError as err:
        console.print(f"[bold red]error:[/] {err}")
        raise typer.Exit(1) from None
    results = run_comparison(out, config)
    if videos:
        from learners.experiments.videos import write_run_videos

        for path in write_run_videos(planned_runs(out, config), out, suffix=".gif"):
            console.print(f"video: {path}")
    if compact:
        for table in compact_tables(results, config):
            console.print(table)
    else:
        from rich.markdown import Markdown

        console.print(Markdown(markdown_tables(results, config)))
    console.print(f"table: {out / 'results.md'}", soft_wrap=True)  # a path is never broken over lines
    for part in config.parts:
        console.print(f"plot:  {out / f'curves-{part}.png'}", soft_wrap=True)


def compact_tables(results: list[dict[str, Any]], config: Any) -> list[Table]:
    """Per part, how many runs of each learner reach the goal at the end and hold it, and their mean final return."""
    import numpy as np

    from learners.experiments.gridworld import PARTS, summarize

    tables = []
    for part, rows in summarize(results, config).items():
        title = f"{PARTS[part][0]}: {config.seeds} seeds, {config.steps} updates"
        table = Table(title=title, caption="runs whose greedy policy reaches the goal; the best return is 6 (details: results.md)")
        for column in ("learner", "reach the goal", "held", "final return"):
            table.add_column(column, justify="left" if column == "learner" else "right")
        for row in rows:
            returns = [r["final_return"] for r in results if r["group"] == part and r["label"] == row["variant"]]
            mean = f"{np.mean(returns):.1f}" if returns else "-"
            table.add_row(row["variant"], f"{row['final']}/{row['planned']}", f"{row['held']}/{row['trained']}", mean)
        tables.append(table)
    return tables
