"""CLI commands of the bo area: ``farm bo demo``."""

from __future__ import annotations

from typing import Annotated

import typer

bo_app = typer.Typer(help="The Bayesian-optimisation engine.", no_args_is_help=True)


@bo_app.command("demo")
def demo(
    seed: Annotated[int, typer.Option(help="Seed of the run (and of the simulated noise).")] = 7,
    n_init: Annotated[int, typer.Option(help="Initial design size.")] = 6,
    n_infill: Annotated[int, typer.Option(help="EQI infill iterations.")] = 10,
    n_final: Annotated[int, typer.Option(help="Final evaluations of the chosen point.")] = 3,
    kernel: Annotated[str, typer.Option(help="matern32 or sklearn_ard_matern.")] = "matern32",
    eqi_variant: Annotated[str, typer.Option(help="picheny or mlrmbo.")] = "picheny",
) -> None:
    """Optimise a noisy 2-D toy success rate (15 Bernoulli attempts per evaluation) and print
    every iteration and the result: a quick look at the engine without a simulator."""
    import numpy as np

    from coordinator.bo import BOConfig, BORun
    from shared.space import SearchSpace

    cfg = BOConfig.parse(
        {"n_init": n_init, "n_infill": n_infill, "n_final": n_final, "kernel": kernel, "eqi_variant": eqi_variant}
    )
    space = SearchSpace.from_bounds({"x": (-2.0, 2.0), "y": (0.0, 5.0)})
    rng = np.random.default_rng(seed)
    run = BORun(space, cfg, seed=seed)
    while not run.done:
        for p in run.ask():
            prob = float(np.exp(-((p.params["x"] - 0.5) ** 2) - (p.params["y"] - 3.0) ** 2))
            score = 100.0 * rng.binomial(15, prob) / 15.0
            run.tell(p.iteration, score)
            typer.echo(
                f"{p.iteration:>3} {p.phase.value:<8} x={p.params['x']:+.3f} y={p.params['y']:.3f} "
                f"score={score:5.1f} (true {100 * prob:5.1f})"
            )
    res = run.result
    typer.echo(f"result: iteration {res.best_iteration}, params {res.best_params}, final mean {res.final_mean:.1f}")


def register(app: typer.Typer) -> None:
    """Add this area's commands to the root app."""
    app.add_typer(bo_app, name="bo")
