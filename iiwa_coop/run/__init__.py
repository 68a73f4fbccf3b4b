"""From a scenario to a finished run: assembly (scene, start, trajectory, schedule, faults,
controller), the loop, one run end to end, several controllers side by side, the viewer."""
