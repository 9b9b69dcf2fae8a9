"""`gvl sim generate` (simulated Meta-World episodes with simulator labels) and `gvl sim experiment`
(do an estimator's values make better policies: filter or weight, train, evaluate)."""
from __future__ import annotations

import argparse
from pathlib import Path

NAME = "sim"
HELP = "simulated robot episodes with known success (Meta-World; needs the `sim` extra)"


def _names(text: str) -> tuple[str, ...]:
    return tuple(filter(None, (part.strip() for part in text.split(","))))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from gvl.sim.generate import GenerationConfig
    from gvl.sim.policies import KINDS
    from gvl.sim.render import METAWORLD_CAMERAS
    from gvl.sim.tasks import TASKS

    defaults = GenerationConfig()
    sub = parser.add_subparsers(dest="sim_command", required=True, metavar="SUBCOMMAND")
    gen = sub.add_parser("generate", formatter_class=parser.formatter_class, help="render a labelled set of episodes as a LeRobot dataset plus manifest.jsonl",
                         description="Render expert and failure episodes of Meta-World tasks, label each with the "
                                     "simulator's success flag, and write a LeRobot v3.0 dataset with a manifest.")
    gen.add_argument("-o", "--output", required=True, metavar="DIR", help="new folder for the dataset")
    gen.add_argument("--tasks", type=_names, default=defaults.tasks,
                     help=f"comma-separated tasks (default: {len(defaults.tasks)} of them); known: {', '.join(TASKS)}")
    gen.add_argument("--kinds", type=_names, default=defaults.kinds,
                     help=f"comma-separated episode kinds (default: {','.join(defaults.kinds)}); "
                          f"known: {', '.join(KINDS)}")
    gen.add_argument("--episodes-per-kind", type=int, default=defaults.episodes_per_kind, metavar="K",
                     help="episodes of each kind per task")
    gen.add_argument("--camera", type=_names, action="append", metavar="NAME",
                     help=f"Meta-World camera to render, repeatable (or comma-separated): "
                          f"{', '.join(METAWORLD_CAMERAS)} (default: {','.join(defaults.cameras)})")
    gen.add_argument("--size", type=int, default=defaults.size, help="image side in pixels")
    gen.add_argument("--seed", type=int, default=defaults.seed, help="same seed, same episodes")
    gen.add_argument("--horizon", type=int, default=defaults.horizon, help="maximum control steps per episode (80/s)")
    gen.add_argument("--frame-stride", type=int, default=defaults.frame_stride,
                     help="render every Nth control step (80/N frames per second)")
    gen.add_argument("--actions", action="store_true",
                     help="a policy-learning set: every control step (80/s) with its frame, action and state, "
                          "loadable by LeRobot's training (the frame stride does not apply)")
    add_experiment_arguments(sub)


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(part) for part in _names(text))


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in _names(text))


def add_experiment_arguments(sub) -> None:
    from gvl.sim.imitation.bc import TrainSettings
    from gvl.sim.imitation.experiment import POLICIES, ExperimentConfig

    defaults, train = ExperimentConfig(), TrainSettings()
    exp = sub.add_parser(
        "experiment", help="score a `gvl sim generate --actions` set, select or weight its data, train policies, "
                           "evaluate them in the simulator",
        description="The paper's downstream test of a value function: behaviour cloning on all data, on the "
                    "simulator's successes (oracle), on the episodes above each VOC threshold, and AWR-weighted; "
                    "each policy rolled out in Meta-World. Resumable: rerun the same command to continue.")
    exp.add_argument("dataset", type=Path, metavar="DATASET", help="a folder made by `gvl sim generate --actions`")
    exp.add_argument("--output", "-o", type=Path, required=True, metavar="EXP_DIR",
                     help="experiment folder (created; an existing one is resumed)")
    exp.add_argument("--run", type=Path, metavar="RUN_DIR",
                     help="use this finished `gvl score` run of DATASET instead of scoring it here")
    exp.add_argument("--model", help="score with this VLM (GVL proper), e.g. gemini-2.5-flash "
                                     "(default: the offline embedding baseline)")
    exp.add_argument("--estimator", help="estimator name (default: gvl with a model, else embedding)")
    exp.add_argument("--base-url", help="API endpoint for an OpenAI-compatible server (vLLM, Ollama, ...)")
    exp.add_argument("--camera", action="append", metavar="KEY", help="camera key to score (default: the first)")
    exp.add_argument("--oracle-only", action="store_true", help="no scoring: only all data vs the oracle filter")
    exp.add_argument("--dry-run", action="store_true", help="price the scoring (tokens, cost); train nothing")
    exp.add_argument("--thresholds", type=_floats, default=defaults.thresholds, metavar="T,...",
                     help=f"VOC thresholds (default: {','.join(f'{t:g}' for t in defaults.thresholds)})")
    exp.add_argument("--seeds", type=_ints, default=defaults.seeds, metavar="S,...",
                     help=f"training seeds (default: {','.join(map(str, defaults.seeds))})")
    exp.add_argument("--policy", choices=POLICIES, default=defaults.policy,
                     help="policy to train: gvl's MLP on state, or LeRobot's own ACT / Diffusion Policy on state "
                          "(needs LeRobot >= 0.7 on Python >= 3.12) (default: mlp)")
    exp.add_argument("--steps", type=int, default=train.steps, help=f"training steps per policy (default: {train.steps})")
    exp.add_argument("--batch-size", type=int, default=train.batch_size, help=f"frames per training step (default: {train.batch_size})")
    exp.add_argument("--eval-episodes", type=int, default=defaults.eval_episodes,
                     help=f"evaluation rollouts per task and policy, fresh scenes (default: {defaults.eval_episodes})")
    exp.add_argument("--horizon", type=int, help="control steps per evaluation rollout (default: the generation's)")
    exp.add_argument("--awr-tau", type=float, default=defaults.awr_tau, help=f"AWR temperature tau (default: {defaults.awr_tau:g})")


def run(args: argparse.Namespace) -> int:
    if args.sim_command == "experiment":
        return run_experiment_command(args)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from gvl.sim import require_sim
    from gvl.sim.generate import GenerationConfig, generate_dataset, plan_episodes

    require_sim()
    cameras = tuple(c for group in args.camera for c in group) if args.camera else GenerationConfig().cameras
    config = GenerationConfig(tasks=args.tasks, kinds=args.kinds, episodes_per_kind=args.episodes_per_kind,
                              cameras=cameras, size=args.size, seed=args.seed, horizon=args.horizon,
                              frame_stride=args.frame_stride, actions=args.actions)
    config.validate()
    console = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=console) as progress:
        bar = progress.add_task("simulating", total=len(plan_episodes(config)))

        def advance(spec, episode) -> None:
            progress.update(bar, advance=1, description=f"{spec.task} {spec.kind}")

        result = generate_dataset(args.output, config, on_episode=advance)
    print_summary(result, Console())
    return 0 if result.records else 1


def print_summary(result, console) -> None:
    """Episodes per kind and how many the simulator counted as successes."""
    from rich.table import Table

    table = Table("kind", "episodes", "successes", "success rate")
    for kind, (good, total) in result.success_rate_by_kind().items():
        table.add_row(kind, str(total), str(good), f"{good / total:.0%}")
    console.print(table)
    frames_per_s = result.frames_rendered / result.seconds if result.seconds else 0.0
    console.print(f"{len(result.records)} episodes ({len(result.errors)} failed) written to {result.root} "
                  f"in {result.seconds:.0f} s ({frames_per_s:.1f} camera frames/s incl. physics and encoding); "
                  f"labels in {result.root / 'manifest.jsonl'}")


def run_experiment_command(args: argparse.Namespace) -> int:
    import dataclasses

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from gvl.sim import require_sim
    from gvl.sim.imitation.bc import TrainSettings
    from gvl.sim.imitation.experiment import ExperimentConfig, run_experiment

    require_sim()
    config = ExperimentConfig(thresholds=args.thresholds, seeds=args.seeds, eval_episodes=args.eval_episodes,
                              horizon=args.horizon, awr_tau=args.awr_tau, policy=args.policy,
                              train=dataclasses.replace(TrainSettings(), steps=args.steps, batch_size=args.batch_size))
    config.validate()
    console = Console(stderr=True)
    run_dir = args.run
    if args.dry_run:
        return _price_scoring(args)
    if run_dir is None and not args.oracle_only:
        run_dir = _score(args, console)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=console) as progress:
        bar = progress.add_task("training and evaluating", total=None)

        def on_job(job, row, done, total) -> None:
            status = "" if row is None else f" (last: {row['selection']} seed {row['seed']}: " \
                                                f"{row.get('success_rate', float('nan')):.0%})"
            progress.update(bar, total=total, completed=done,
                            description=f"{job.selection.name} seed {job.seed}{status}")

        result = run_experiment(args.dataset, args.output, config, run_dir=run_dir, on_job=on_job)
    print_experiment(result, Console())
    return 0


def _score(args: argparse.Namespace, console):
    from gvl.demo import run_demo

    result = run_demo(args.output, dataset=args.dataset, model=args.model, estimator=args.estimator,
                      offline=not args.model and not args.estimator, cameras=args.camera or (),
                      base_url=args.base_url, say=console.print)
    console.print(f"scored {args.dataset} into {result.run} (report: {result.report})")
    return result.run


def _price_scoring(args: argparse.Namespace) -> int:
    from gvl.demo import choose_estimator, score_settings
    from gvl.scoring import estimate_dataset

    choice = choose_estimator(args.model, args.estimator, offline=not args.model and not args.estimator)
    settings = score_settings(args.dataset.resolve(), choice, args.camera or (), args.base_url)
    print(estimate_dataset(settings.dataset, settings.estimator))
    return 0


def print_experiment(result, console) -> None:
    """The summary table: success rate per selection with its intervals."""
    from rich.table import Table

    table = Table("selection", "episodes kept", "kept that succeeded", "seeds", "success rate",
                  "95% CI (seeds)", "rollouts")
    for r in result.summary:
        rate = r.get("success_rate")
        table.add_row(r["selection"], str(r["kept_episodes"]), str(r["kept_successful"]), str(r["seeds"]),
                      "-" if rate is None else f"{rate:.1%}",
                      "-" if rate is None else f"[{r['ci_low']:.1%}, {r['ci_high']:.1%}]",
                      str(r.get("rollouts", 0)))
    console.print(table)
    for note in result.notes:
        console.print(f"note: {note}")
    console.print(f"tables: {result.root / 'summary.csv'}, {result.root / 'results.csv'}; "
                  f"figure: {result.figure}; {result.seconds:.0f} s")
