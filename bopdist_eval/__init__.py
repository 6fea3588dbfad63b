"""bopdist-eval: evaluation of 6D object pose distributions (BOP'19, BOP'24 and BOP-Distrib protocols).

Python API (the ``bopdist`` command is a thin layer over it)::

    from bopdist_eval import BopDataset, read_results, score_bop19, score_distribution
    dataset = BopDataset("/path/to/bop", "tless", "test")
    score = score_bop19(read_results("method_tless-test.csv"), dataset)
    score.metrics["mssd"].AR, score.summary()
"""

from importlib import import_module

from bopdist_eval._version import __version__

# Names of the API and the module each comes from, imported on first use: ``import
# bopdist_eval.geometry.rotations`` (or any low layer) must not load pandas and the evaluation layer.
_API = {
    "bopdist_eval.data.datasets": ("BopDataset", "DatasetParams", "GTInstance", "Target"),
    "bopdist_eval.data.results": ("LoadIssue", "PoseResults", "ResultsFileError", "read_results", "write_results"),
    "bopdist_eval.evaluate.bop19": ("Bop19Params", "Bop19Score", "score_bop19"),
    "bopdist_eval.evaluate.bop24": ("Bop24Params", "Bop24Score", "score_bop24"),
    "bopdist_eval.evaluate.distribution": ("DistributionParams", "DistributionScore", "score_distribution"),
    "bopdist_eval.gt": ("GlobalSymmetryGT", "GTSource", "IdentityGT"),
    "bopdist_eval.evaluate.runner": ("leaderboard", "score_files"),
    "bopdist_eval.geometry.symmetries": ("SymmetryParams", "symmetry_transforms"),
    "bopdist_eval.io": ("DataFileError",),
    "bopdist_eval.metrics.pose_distances": ("PoseDistance", "PoseSet", "max_projective_distance",
                                            "max_surface_distance"),
}
_MODULE_OF = {name: module for module, names in _API.items() for name in names}


def __getattr__(name: str):
    if name in _MODULE_OF:
        value = getattr(import_module(_MODULE_OF[name]), name)
        globals()[name] = value  # later look-ups skip this function
        return value
    raise AttributeError(f"module 'bopdist_eval' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_MODULE_OF))


__all__ = [*_MODULE_OF, "__version__"]
