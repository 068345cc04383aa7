"""Experiment kinds: one module each, `run(ctx, config) -> {"title", "summary"}`."""

from __future__ import annotations


def _render(ctx, cfg):
    from .render import run
    return run(ctx, cfg)


def _time_vs_error(ctx, cfg):
    from .time_vs_error import run
    return run(ctx, cfg)


def _stability(ctx, cfg):
    from .stability import run
    return run(ctx, cfg)


def _gradcheck(ctx, cfg):
    from .gradcheck import run
    return run(ctx, cfg)


def _fit(ctx, cfg):
    if cfg.data is not None:  # your own volume and images
        from .fit_data import run
    else:
        from .fit import run
    return run(ctx, cfg)


KIND_FUNCTIONS = {"render": _render, "time_vs_error": _time_vs_error, "stability": _stability,
                  "gradcheck": _gradcheck, "fit": _fit}


def _paper(name):
    def run(ctx, cfg):
        from . import paper
        return getattr(paper, name)(ctx, cfg)
    return run


KIND_FUNCTIONS.update({"paper_fig5": _paper("run_fig5"), "paper_fig6": _paper("run_fig6"),
                       "paper_table1": _paper("run_table1")})
