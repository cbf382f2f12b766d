"""The paper's validation experiments: resolved DEM vs reduced DEM from the same initial state.

Each experiment builds the scene twice from the same initial state (two independent particle
sets), runs the resolved DEM on one and the reduced variant on the other with identical
control signals, in the same process, and reports (paper Table 1):

- ``t_res / t_real``, ``t_red / t_real`` and the speed-up (wall time of the stepping only;
  sampling and analysis are excluded from both);
- the reduction factor R = mean N_A / N (0 for fully reduced);
- the accuracy ``1 - error`` with the name of the error used.

Experiments (:data:`EXPERIMENTS`):

``pile-discharge`` (paper Fig. 6/7) fully reduced: a filled pile discharged at a constant
outlet velocity. Error: the exit-time mean absolute deviation relative to the mean resolved exit
time (the paper's "about 10 %"). Also: E_v over time of the model predicting from the resolved
run's occupancy (eq. 12), exit-time std/MAD, outflow-rate histograms.

``pile-fill`` (paper Fig. 8/9) adaptive: from empty, variable inflow and outflow, the outflow
ending at 1 m/s (outside the training range). Error: mean relative surface height error E_h
(eq. 13, relative form) over the samples with at least 20 % of the peak volume; both runs step
in the same chunks (``ceil(dt_red / dt)`` DEM steps) and are sampled at the same instants with
the same control values.

``blade`` (paper Fig. 12-14): the standard blade trajectory, reduced with the engine resolving
particles that leave the co-moving grid until they are at rest. Error: E_h of the final surface;
also E_v over time and the blade force (predicted vs measured reaction).

``heldout-pile`` and ``heldout-blade`` (:mod:`granrom.core.experiments.heldout`): the same
pairs of runs under control profiles no campaign trained on (the seeded generator
:mod:`granrom.core.profiles.heldout`) or a user's profile files, with the medians over the
profiles. Every experiment reports the fraction of its reduced run's predictions that
extrapolated (``extrapolated_fraction``; counts in ``extrapolation``).

Everything is parameterised by the scene ``scale`` and the durations so a small version runs on
two cores; the model file must match the scene's grid (``--model``).
"""
from granrom.core.experiments.blade import blade, push_force_errors
from granrom.core.experiments.common import EXPERIMENTS, ExperimentResult, synthetic_model_for
from granrom.core.experiments.output import plot, plot_sweep, table, write_json
from granrom.core.experiments.paper_size import blade_paper, pile_fill_paper
from granrom.core.experiments.pile_discharge import pile_discharge
from granrom.core.experiments.pile_fill import fill_schedule, pile_fill
from granrom.core.experiments.quick_model import quick_pile_model
from granrom.core.experiments.throughput import step_throughput
from granrom.core.experiments.heldout import heldout_blade, heldout_pile

__all__ = ["EXPERIMENTS", "ExperimentResult", "blade", "blade_paper", "pile_fill_paper", "fill_schedule",
           "heldout_blade", "heldout_pile", "pile_discharge", "pile_fill", "plot", "plot_sweep",
           "push_force_errors", "quick_pile_model", "step_throughput", "synthetic_model_for", "table", "write_json"]
