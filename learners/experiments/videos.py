"""One video per learner next to a study's curve plots: the first evaluation episode of each learner's first seed.

For `ma-offline sweep --videos` and `compare-gridworld --videos`: after the
runs finish, `write_run_videos(runs, out)` loads each (group, label)'s
lowest-seed run folder with `learners.read_run` and films one evaluation
episode into ``out/video-GROUP-LABEL.mp4`` (GROUP and LABEL as in the curve
plots' names).
"""

from __future__ import annotations

from pathlib import Path

from learners.experiments.runs import Run, output, slug


def write_run_videos(runs: list[Run], out: str | Path, *, suffix: str = ".mp4", seed: int = 0, every: int = 1) -> list[Path]:
    """Film each learner (label) of each group once; returns the video paths. Runs without a checkpoint are skipped."""
    import learners

    out = Path(out)
    first: dict[tuple[str, str], Run] = {}
    for run in sorted(runs, key=lambda r: r.seed):
        first.setdefault((run.group, run.label), run)
    written = []
    for (group, label), run in first.items():
        if not (Path(run.out_dir) / "checkpoint.pt").is_file():
            continue
        loaded = learners.read_run(run.out_dir, device="cpu")
        path = output(out, f"video-{slug(group)}-{slug(label)}{suffix}")
        options = {"every": every, "label": f"{label}, step {loaded.step}"}
        learners.evaluate(
            loaded.learner, loaded.env_id, episodes=1, seed=seed, env_kwargs=loaded.env_kwargs, record=path, record_options=options
        )
        written.append(path)
    return written
