"""What is made of a run: the recorded :class:`~iiwa_coop.results.rollout.Rollout`, its
metrics, figures, video and report, and the run folder's safe writes. Nothing here runs a
simulation."""
