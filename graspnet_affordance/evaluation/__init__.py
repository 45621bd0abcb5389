"""Evaluation (seed App. B, Ch. 8): how good a match, a ranked list of hypotheses and a run are.

* :mod:`.assessment` - Algorithm 9 (IoU and hand-orientation error against every ground-truth grasp type);
* :mod:`.measures` - Top N, rate of coverage, precision, probability of success, the random baselines and the
  coverage-precision curve over one threshold;
* :mod:`.runs` - a run's images.csv and matches.csv as typed records (``Views``, ``Matches``), its bank's
  filtering settings, a sweep's per-fold metrics (``FoldMetrics``);
* :mod:`.curves` - coverage-precision and kappa curves, the top 1 by aspect, box sources (Fig. 8.60), the
  curves over folds and their means;
* :mod:`.stats` - paired t-tests, the exact McNemar test, Fisher's exact test, the binomial test against chance,
  Bonferroni corrections;
* :mod:`.boxes` - boxes and seeds on a grasp region (Algorithm 10) against boxes placed at random (chance);
* :mod:`.summary` - a leave-one-object-out sweep's precision table and Fig. 8.32's t-tests (``task=summarize``);
* :mod:`.compare` - two settings' top 1 on the same folds (Table 8.1's rows);
* :mod:`.variants` - Table 7.1's detector variants; :mod:`.generalisation` - view category against top-1
  model category (Figs. 8.33-8.59);
* :mod:`.figures` - their figures.

Nothing here matches images: the inputs are boxes, orientations, scores and verdicts, so the measures serve the
evaluation task, step II's validation and the experiments alike.
"""
