"""bbhec: globally optimal L∞ hand-eye calibration with a certificate.

Typical use::

    import bbhec
    problem = bbhec.load_corr("corr.npz")          # or bbhec.Problem.from_arrays(...)
    sol = bbhec.solve(problem, bbhec.Options(rel_tol=1e-3))
    print(sol.summary())                            # X, quaternion (w, x, y, z), error, bound
    sol.save_json("corr.result.json")
    score = bbhec.evaluate(problem, other_X)        # score another tool's answer

The search itself runs in the compiled Rust extension ``bbhec._core``; everything else
(validation, undistortion, synthetic data, the CLI) is plain Python + numpy.
"""
from ._version import __version__
from .errors import InputError
from .problem import Problem
from .io import load_corr, save_corr
from .solution import Evaluation, Solution
from .api import Options, evaluate, solve
from . import synth  # noqa: E402  (bbhec.synth.make_problem works after a plain `import bbhec`)

__all__ = [
    "__version__",
    "InputError",
    "Problem",
    "load_corr",
    "save_corr",
    "Options",
    "Solution",
    "Evaluation",
    "solve",
    "evaluate",
    "synth",
]
