"""Evaluation: the paper's reconstruction metrics (Eq. 9-12, Table 1, `eval.metrics`), the measures on
silhouettes that the manipulation scores share (`eval.silhouette`: coverage, silhouette similarity),
the toolkit's one bootstrap of means (`eval.bootstrap`), and the evaluation of a checkpoint per source.

The package imports none of its modules, so that a stage using one measure (a trial's coverage, a gap
analysis' bootstrap) does not reach, and depend on, the reconstruction network behind the others."""
