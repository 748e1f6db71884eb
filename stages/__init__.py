"""The stage graph, declared once: it feeds ``python -m pipeline`` and ``dvc.yaml``.

Each stage module is thin: read its inputs, call the engine or the analysis, return one
dataset (plus metrics, plus figure files for ``figures``).
"""
from pipeline.graph import Stage

_COMMON = ("pipeline/artefacts.py", "stages/common.py")
_ENGINE = ("pipeline/dem",)
#: fields only the config's own validation reads (the time-step and servo limits): changing them re-runs nothing
_VALIDATION_ONLY = ("integration.max_dt_fraction", "integration.allow_unstable_dt",
                    "integration.allow_unstable_servo")

STAGES: list[Stage] = [
    Stage("packing", "grading fit and frictionless compaction of a random gas into a dense packing",
          sections=("scene", "contact", "integration", "packing"), inputs=(),
          compute="stages.packing:compute",
          code=("stages/packing.py", "pipeline/grading.py") + _COMMON + _ENGINE,
          exclude=("contact.friction", "contact.local_damping") + _VALIDATION_ONLY),  # frictionless, own damping
    Stage("consolidation", "isotropic consolidation to the confining stress, then equilibrium with friction",
          sections=("scene", "contact", "integration", "consolidation"), inputs=("packing",),
          compute="stages.consolidation:compute",
          code=("stages/consolidation.py",) + _COMMON + _ENGINE, exclude=_VALIDATION_ONLY),
    Stage("biaxial", "constant-rate axial compression with sigma11 held by a servo; time series and snapshots",
          sections=("scene", "contact", "integration", "consolidation", "biaxial"), inputs=("consolidation",),
          compute="stages.biaxial:compute",
          code=("stages/biaxial.py",) + _COMMON + _ENGINE, exclude=_VALIDATION_ONLY),
    Stage("voidcells", "particle graph and void cells of each snapshot pair's first snapshot",
          sections=("voidcells",), inputs=("biaxial",),
          compute="stages.voidcells:compute",
          code=("stages/voidcells.py", "pipeline/voidcells") + _COMMON),
    Stage("slip", "void-cell velocity gradients and left/right slip fields at (a) initial loading, (b) peak, (c) softening",
          sections=("slip",), inputs=("biaxial", "voidcells"),
          compute="stages.slip:compute",
          code=("stages/slip.py", "pipeline/voidcells") + _COMMON),
    Stage("figures", "Figures 3, 4 and 5 (PNG and PDF) and the data behind them",
          sections=("figures",), inputs=("biaxial", "voidcells", "slip"),
          compute="stages.figures:compute",
          code=("stages/figures.py",) + _COMMON, extra_folder="figures"),
]

STAGE_NAMES = [s.name for s in STAGES]

#: Studies: cached like stages, run by ``python -m pipeline study NAME``, not part of ``all``.
_SIM = ("scene", "contact", "integration", "packing", "consolidation", "biaxial")
_SIM_CODE = ("stages/packing.py", "stages/consolidation.py", "stages/biaxial.py", "pipeline/grading.py") + _COMMON + _ENGINE
STUDIES: list[Stage] = [
    Stage("study_accuracy", "error against run time over loading rate and dt, with the seed spread",
          sections=_SIM, inputs=("consolidation",), compute="pipeline.study:accuracy",
          code=("pipeline/study.py",) + _SIM_CODE, extra_folder="study_accuracy",
          check="pipeline.study:accuracy_grid"),
    Stage("study_consolidation", "e0 and mean overlap against confining stress and compaction friction",
          sections=_SIM[:5], inputs=("packing",), compute="pipeline.study:consolidation_scan",
          code=("pipeline/study.py",) + _SIM_CODE, extra_folder="study_consolidation"),
    Stage("study_stability", "stiff and extreme scenes: stable, or stopped with a message",
          sections=_SIM, inputs=(), compute="pipeline.study:stability",
          # the config's checks too: its table says which cases they refuse and what they estimate
          code=("pipeline/study.py", "pipeline/config.py") + _SIM_CODE, extra_folder="study_stability"),
    Stage("study_band_clipping", "band angles with phi clipped at several quantiles of |phi|, against the slip stage's",
          sections=("slip",), inputs=("biaxial", "voidcells", "slip"), compute="pipeline.study:band_clipping",
          code=("pipeline/study.py", "stages/slip.py", "stages/voidcells.py", "pipeline/voidcells") + _COMMON,
          extra_folder="study_band_clipping"),
]
