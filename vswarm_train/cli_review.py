"""``vswarm review``: queue the labels a person should look at and serve the page to fix them
(``run``, the default), then write the fixes into the dataset (``apply``)."""

from __future__ import annotations

import threading
import webbrowser
from pathlib import Path
from typing import Annotated

import typer

from . import options as o
from . import terminal as show
from .review.apply import apply_review, read_answer
from .review.queue import ReviewConfig, build_queue, detector_opinion, read_queue, review_folder
from .review.server import ReviewState, make_server, page_url
from .train_config import TrainConfig

review_app = typer.Typer(
    cls=o.DefaultCommandGroup,
    help="Review the autolabels: vswarm review DATASET (queue and page); vswarm review apply.",
    no_args_is_help=True,
)
DatasetArg = Annotated[Path, typer.Argument(help="A dataset `vswarm label` wrote.")]


@review_app.command("run")
def review_run(
    dataset: DatasetArg,
    weights: Annotated[Path | None, o.opt(ReviewConfig, "weights")] = None,
    cfg: o.ModelCfgOpt = TrainConfig.cfg,
    per_flight: Annotated[int, o.opt(ReviewConfig, "per_flight")] = ReviewConfig.per_flight,
    suspects: Annotated[int, o.opt(ReviewConfig, "suspects")] = ReviewConfig.suspects,
    overwrite: Annotated[bool, o.opt(ReviewConfig, "overwrite")] = False,
    serve: Annotated[bool, typer.Option(help="Serve the page (--no-serve: queue only).")] = True,
    port: Annotated[int, typer.Option(help="Port on 127.0.0.1 (0: a free one).")] = 0,
    browser: Annotated[bool, typer.Option(help="Open the page in the browser.")] = True,
) -> None:
    """Queue each flight's most suspect labels and the frames whose fix teaches the size map
    most (review/queue.csv, a LabelMe JSON per frame), then serve the page to answer them."""
    rcfg = ReviewConfig(
        per_flight=per_flight, suspects=suspects, weights=weights, overwrite=overwrite
    )
    queue = review_folder(dataset) / "queue.csv"
    if queue.exists() and not overwrite:
        items = read_queue(dataset)
        done = sum(read_answer(dataset, item) is not None for item in items)
        show.console.print(
            f"{queue}: {len(items)} frames queued, {done} reviewed (--overwrite queues anew)"
        )
    else:
        opinion = detector_opinion(weights, cfg, rcfg.conf) if weights else None
        items = build_queue(dataset, rcfg, opinion, log=show.say)
        show.console.print(f"queue: {queue} ({len(items)} frames)")
    if not serve:
        return
    state = ReviewState(dataset)
    server = make_server(state, port)
    url = page_url(server, state)
    show.console.print(f"review page: {url}  (Ctrl+C stops; every answer is saved at once)")
    if browser:
        threading.Timer(0.5, webbrowser.open, (url,)).start()
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    show.console.print(f"then: vswarm review apply {dataset} [--refit]")


@review_app.command("apply")
def review_apply(
    dataset: DatasetArg,
    refit: Annotated[
        bool,
        typer.Option(
            help="Fit the size map from the reviewed frames (per flight where it has enough) "
            "and relabel each flight with it."
        ),
    ] = False,
) -> None:
    """Write the reviewed frames into the dataset's labels (rejected frames leave it)."""
    result = apply_review(dataset, refit=refit, log=show.say)
    if result.pending:
        show.console.print(f"{result.pending} queued frames not reviewed yet")
