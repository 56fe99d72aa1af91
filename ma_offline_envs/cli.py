"""`ma-offline`: list, show, build, delete and verify datasets; check and render environments; commands of plug-ins."""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from typer.core import TyperGroup

import ma_offline_envs  # imports no Gymnasium, PettingZoo or numpy: each command imports what it needs, in its body
from ma_offline_envs.data.errors import DatasetError

console = Console()
errors = Console(stderr=True)
DEBUG_VARIABLE = "MA_OFFLINE_DEBUG"  # set it to 1 to see the traceback behind an error line


class OneLineErrors(TyperGroup):
    """Every expected failure of a command (the project's errors, bad values, OS errors) as one `error:` line, exit code 1.

    The project's errors subclass ValueError (datasets, checkpoints, runs) or KeyError (unknown names).

    The commands of other installed packages (`plugin_commands`) join when they are first needed: when the commands
    are listed (``--help``, completion) or a name is not one of ours; ``ma-offline list`` and ``show`` start without them.
    """

    def list_commands(self, ctx):  # noqa: ANN001, ANN201 - click's signature
        self._add_plugin_commands()
        return super().list_commands(ctx)

    def get_command(self, ctx, cmd_name):  # noqa: ANN001, ANN201 - click's signature
        command = super().get_command(ctx, cmd_name)
        if command is None and self._add_plugin_commands():
            command = super().get_command(ctx, cmd_name)
        return command

    def _add_plugin_commands(self) -> bool:
        """Add the plugins' commands (once, after ours, never replacing one); whether this call added any."""
        if getattr(self, "_plugins_added", False):
            return False
        self._plugins_added = True
        new = {name: command for name, command in plugin_commands().items() if name not in self.commands}
        for name, command in new.items():
            self.add_command(command, name)
        return bool(new)

    def invoke(self, ctx):  # noqa: ANN001, ANN201 - click's signature
        try:
            return super().invoke(ctx)
        except (ValueError, KeyError, OSError) as err:
            if os.environ.get(DEBUG_VARIABLE):
                raise
            fail(str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err))
        except KeyboardInterrupt:  # Ctrl-C: one line, not click's silent exit
            errors.print("interrupted (Ctrl-C); `train` and `sweep` run again resume from their last checkpoints", soft_wrap=True)
            raise typer.Exit(130) from None


# Plain click help (rich_markup_mode=None): Typer's rich help imports a Markdown parser, about 0.15 CPU-s of every `--help`.
app = typer.Typer(
    cls=OneLineErrors,
    help="Offline multi-agent RL environments and datasets.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
)

SeedOption = Annotated[Optional[int], typer.Option(help="Build or load the recipe's variant for this dataset seed.")]  # noqa: UP045
RootOption = Annotated[Optional[Path], typer.Option(help="Minari datasets folder (default: $MINARI_DATASETS_PATH or ~/.minari/datasets).")]  # noqa: UP045


def fail(message: str, code: int = 1) -> None:
    errors.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True)
    raise typer.Exit(code)


@app.callback()
def trust(
    trust_module: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(
            "--trust-module",
            help="Let datasets name environments ('module:callable') of this module; repeat (also $MA_OFFLINE_TRUSTED_MODULES).",
        ),
    ] = None,
) -> None:
    """Offline multi-agent RL environments and datasets."""
    from ma_offline_envs.trust import trust_modules

    trust_modules(*(trust_module or []))


@app.command("list")
def list_command(
    root: RootOption = None,
    long: Annotated[bool, typer.Option("--long", "-l", help="Add each dataset's description and folder.")] = False,
) -> None:
    """List the known datasets (built or not) and the local multi-agent datasets."""
    table = Table(title="ma_offline_envs datasets")
    columns = ("ID", "on disk", "description", "folder") if long else ("ID", "on disk")
    for column in columns:
        table.add_column(column, overflow="fold")
    for info in ma_offline_envs.list_datasets(root):
        row = (info.dataset_id, "yes" if info.local else "no", info.description, str(info.path))
        table.add_row(*row[: len(columns)])
    console.print(table)


def card(dataset: ma_offline_envs.MultiAgentDataset) -> Table:
    """The dataset card: spaces, size, returns, behavior, provenance."""
    from ma_offline_envs.data.card import behavior_rows, card_rows

    table = Table(title=dataset.dataset_id, show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value", overflow="fold")
    for name, value in card_rows(dataset):
        table.add_row(name, value)
    behavior = [f"{' / '.join(combo)}: {count} episodes, mean return {mean:.2f}" for combo, count, mean in behavior_rows(dataset)]
    table.add_row("behavior", "\n".join(behavior))
    return table


@app.command()
def show(
    dataset_id: Annotated[str, typer.Argument(help="Dataset ID, e.g. cliffnav/random-v0.")],
    seed: SeedOption = None,
    root: RootOption = None,
    build: Annotated[bool, typer.Option(help="Build a known dataset that is not on disk yet.")] = True,
) -> None:
    """Show a dataset's card (building a known dataset first if needed)."""
    console.print(card(ma_offline_envs.load_dataset(dataset_id, seed=seed, root=root, build=build)))


@app.command()
def build(
    dataset_ids: Annotated[list[str], typer.Argument(help="One or more known dataset IDs.")],
    seed: Annotated[Optional[list[int]], typer.Option(help="Dataset seed(s); repeat for several variants.")] = None,  # noqa: UP045
    root: RootOption = None,
    force: Annotated[bool, typer.Option(help="Rebuild even if the dataset is on disk.")] = False,
) -> None:
    """Build datasets from their recipes (kept if already on disk, unless --force)."""
    for dataset_id in dataset_ids:
        for s in seed or [None]:
            path = ma_offline_envs.build_dataset(dataset_id, seed=s, root=root, force=force)
            console.print(f"[green]ready[/] {path}")


@app.command()
def delete(
    dataset_id: Annotated[str, typer.Argument(help="ID of a local dataset, e.g. cliffnav/random-v0 (not a path).")],
    root: RootOption = None,
) -> None:
    """Delete a local dataset (only ever a folder inside the datasets root)."""
    ma_offline_envs.delete_dataset(dataset_id, root)
    console.print(f"deleted {dataset_id}")


@app.command()
def doctor(
    root: RootOption = None,
    clean: Annotated[bool, typer.Option(help="Remove what killed builds left behind (else only report it).")] = True,
    verify: Annotated[
        bool, typer.Option(help="Hash every data file again (else a file unchanged since its last sha256 check is not rehashed).")
    ] = False,
) -> None:
    """Verify every local dataset (format, manifest, sha256, behavior policies) and clean up after killed builds; exit 1 if any fails."""
    from ma_offline_envs.data import storage
    from ma_offline_envs.data.api import check_input_files, local_dataset_ids
    from ma_offline_envs.data.recipes import resolve

    for leftover in storage.stale_staging(root, remove=clean):
        console.print(f"{'removed' if clean else 'found'} the staging folder of a killed build: {leftover}")
    table = Table(title=f"local datasets in {storage.datasets_root(root)}")
    for column in ("ID", "check"):
        table.add_column(column, overflow="fold")
    failed = 0
    for dataset_id in local_dataset_ids(root):
        try:
            metadata = storage.check_dataset(dataset_id, root, verify=verify)
            known = resolve(dataset_id)
            if known is not None:
                check_input_files(dataset_id, known[0], metadata)
            table.add_row(dataset_id, "[green]ok[/]")
        except DatasetError as err:
            failed += 1
            table.add_row(dataset_id, f"[red]{escape(str(err))}[/]")
    console.print(table)
    if failed:
        fail(f"{failed} dataset(s) failed their checks; rebuild them with `ma-offline build ID --force`")


@app.command()
def envs() -> None:
    """List the environments this package registers."""
    from ma_offline_envs.registration import GYMNASIUM_ENVS, PETTINGZOO_ENVS

    table = Table(title="environments")
    table.add_column("registry")
    table.add_column("ID")
    for env_id in PETTINGZOO_ENVS:
        table.add_row("pettingzoo (parallel, aec)", env_id)
    for env_id in GYMNASIUM_ENVS:
        table.add_row("gymnasium (joint MDP)", env_id)
    console.print(table)


@app.command("check-env")
def check_env(
    env_id: Annotated[str, typer.Argument(help="A PettingZoo ID of this package, e.g. ma_offline_envs/cliff_nav-v0.")],
    cycles: Annotated[int, typer.Option(help="Cycles for the API tests.")] = 200,
) -> None:
    """Run PettingZoo's API, seed and render checkers (and Gymnasium's on the joint view)."""
    from ma_offline_envs.checks import run_checks

    try:
        results = run_checks(env_id, cycles=cycles)
    except KeyError as err:
        fail(str(err))
    failed = 0
    for name, error in results:
        if error is None:
            console.print(f"[green]pass[/] {name}")
        else:
            failed += 1
            console.print(f"[red]FAIL[/] {name}: {error}")
    if failed:
        raise typer.Exit(1)


@app.command()
def render(
    dataset_id: Annotated[str, typer.Argument(help="Dataset whose episode to render.")],
    episode: Annotated[Optional[int], typer.Option(help="Episode index (default: chosen by --pick).")] = None,  # noqa: UP045
    pick: Annotated[
        str,
        typer.Option(
            help="Without --episode: 'auto' (a successful episode if any, else the longest), 'best' (highest return), "
            "'longest' or 'success'."
        ),
    ] = "auto",
    out: Annotated[Path, typer.Option(help="Output file: .mp4 (H.264), .gif (animation) or .png (filmstrip).")] = Path("episode.png"),
    fps: Annotated[Optional[float], typer.Option(help="Frames per second of a video (default: the environment's render_fps).")] = None,  # noqa: UP045
    every: Annotated[
        int, typer.Option(help="Keep every K-th frame (the default fps is divided by K: videos keep real time; a .png keeps 48 at most).")
    ] = 1,
    max_steps: Annotated[Optional[int], typer.Option(help="Replay at most this many steps.")] = None,  # noqa: UP045
    camera: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="MuJoCo: a camera of the model (default: 'track', which follows the robot, where it exists)."),
    ] = None,
    width: Annotated[Optional[int], typer.Option(help="MuJoCo: frame width (default 320).")] = None,  # noqa: UP045
    height: Annotated[Optional[int], typer.Option(help="MuJoCo: frame height (default 240).")] = None,  # noqa: UP045
    shadows: Annotated[bool, typer.Option(help="MuJoCo: draw shadows (about 10x slower in software OpenGL).")] = False,
    label: Annotated[bool, typer.Option(help="Write each agent's behavior into the frames of a multi-agent episode.")] = True,
    seed: SeedOption = None,
    root: RootOption = None,
) -> None:
    """Replay a dataset episode in its environment and save a video or a filmstrip (frames are streamed, not kept)."""
    from ma_offline_envs.replay import ReplayView, pick_episode, render_episode

    if episode is not None and episode < 0:  # Python's negative index would render another episode without a word
        fail(f"--episode must be 0 or more, got {episode}")
    if fps is not None and not fps > 0:
        fail(f"--fps must be positive, got {fps}")
    view = ReplayView(every=every, max_steps=max_steps, camera=camera, width=width, height=height, shadows=shadows, label=label)
    dataset = ma_offline_envs.load_dataset(dataset_id, seed=seed, root=root)
    index = pick_episode(dataset, pick) if episode is None else episode
    try:
        chosen = dataset.episode(index)
    except IndexError as err:
        fail(str(err))
    path, frames = render_episode(dataset, chosen, out, view, fps=fps)
    console.print(f"episode {index} (return {chosen.episode_return:.1f}, {len(chosen)} steps) -> {path} ({frames} frames)")


@app.command("import-vault")
def import_vault_command(
    path: Annotated[Path, typer.Argument(help="An OG-MARL vault folder, <source>/<env>/<scenario>.vlt, with one folder per uid.")],
    uid: Annotated[str, typer.Option(help="The dataset inside the vault, e.g. Good, Medium, Poor or Replay.")],
    env: Annotated[str, typer.Option(help="Our environment the data is of, e.g. ma_offline_envs/HalfCheetah-2x3-v0.")],
    dataset_id: Annotated[str, typer.Option("--id", help="The new dataset's ID, namespace/name-vN.")],
    env_kwarg: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(help="Environment argument as KEY=VALUE (VALUE read as JSON if it parses); repeat."),
    ] = None,
    team_reward: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="Where the agents' rewards differ: 'sum' or 'mean' of them is the team reward."),
    ] = None,
    root: RootOption = None,
    force: Annotated[bool, typer.Option(help="Replace a dataset of that ID.")] = False,
) -> None:
    """Import a dataset of an OG-MARL Flashbax vault (extra 'vault'), checked against our environment's spaces."""
    from ma_offline_envs.data.storage import read_metadata
    from ma_offline_envs.data.vault import import_vault
    from ma_offline_envs.envs import parse_env_kwargs

    kwargs = parse_env_kwargs(env_kwarg or [])
    import_vault(path, uid, env, kwargs, dataset_id=dataset_id, team_reward=team_reward, root=root, overwrite=force)
    metadata = read_metadata(dataset_id, root)
    vault = metadata["ma_offline_envs"]["recipe"]["params"]["vault"]
    console.print(
        f"[green]imported[/] {dataset_id}: {vault['episodes']} episodes, {metadata['total_steps']} transitions "
        f"({vault['trailing_steps_dropped']} steps of a cut-off last episode dropped; team reward: {vault['team_reward']})",
        soft_wrap=True,
    )


@app.command("export-vault")
def export_vault_command(
    dataset_id: Annotated[str, typer.Argument(help="Dataset ID, e.g. cliffnav/random-v0.")],
    out_dir: Annotated[Path, typer.Argument(help="The vaults folder (OG-MARL's rel_dir); the vault goes in <source>/<env>/<scenario>.vlt")],
    source: Annotated[str, typer.Option(help="The vault's source folder.")] = "ma_offline_envs",
    env_name: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option("--env-name", help="Environment folder (default: gymnasium_mamujoco for OG-MARL's MaMuJoCo scenarios, else our env)."),
    ] = None,
    scenario: Annotated[Optional[str], typer.Option(help="Scenario name (default: OG-MARL's, e.g. 2halfcheetah, else our env).")] = None,  # noqa: UP045
    uid: Annotated[Optional[str], typer.Option(help="The dataset's uid in the vault (default: the ID's name).")] = None,  # noqa: UP045
    exact: Annotated[bool, typer.Option(help="Keep the dataset's dtypes (float64) instead of OG-MARL's float32.")] = False,
    root: RootOption = None,
    force: Annotated[bool, typer.Option(help="Replace a vault uid of that name.")] = False,
) -> None:
    """Export a dataset as an OG-MARL Flashbax vault (extra 'vault'), padded and in float32 as OG-MARL's MaMuJoCo wrapper stores it."""
    from ma_offline_envs.data.vault import export_vault

    names = {"source": source, "env_name": env_name, "scenario": scenario, "uid": uid}
    folder = export_vault(dataset_id, out_dir, **names, exact=exact, root=root, overwrite=force)
    console.print(
        f"[green]wrote[/] {folder}; OG-MARL reads it with Vault(vault_name={str(folder.parent.relative_to(out_dir))!r}, "
        f"vault_uid={folder.name!r}, rel_dir={str(out_dir)!r})",
        soft_wrap=True,
    )


COMMANDS_GROUP = "ma_offline_envs.commands"


@functools.cache
def plugin_commands() -> dict[str, typer.core.TyperCommand]:
    """Commands of other installed packages (the learners add train, sweep, demo, ...) through the entry-point group
    ``ma_offline_envs.commands``: each entry point is a function that takes a Typer app and adds its commands (and
    command groups) to it; they join ``ma-offline`` after its own. The environment package itself imports none of
    them, so it stands alone; and they are found only when needed (`OneLineErrors`): scanning the installed packages'
    entry points and building the plugins' commands costs start-up time that ``list`` and ``show`` do without."""
    from importlib.metadata import entry_points

    plugins = typer.Typer(rich_markup_mode=None)
    for entry_point in entry_points(group=COMMANDS_GROUP):
        entry_point.load()(plugins)
    return dict(typer.main.get_group(plugins).commands)


if __name__ == "__main__":
    app()
