"""Evaluation (seed App. B, Ch. 8): how good a match, a ranked list of hypotheses and a run are.

* :mod:`.assessment` - Algorithm 9 (IoU and hand-orientation error against every ground-truth grasp type);
* :mod:`.measures` - Top N, rate of coverage, precision, probability of success, the random baselines and the
  coverage-precision curve over one threshold.

Nothing here matches images: the inputs are boxes, orientations, scores and verdicts, so the measures serve the
evaluation task, step II's validation and the experiments alike.
"""
