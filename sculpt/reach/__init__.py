"""The reach map: before any path is planned, which faces of the target
the cell can hold the tool on, clear of the workpiece, the table and itself, and why not.

- :mod:`.poses`: face samples and the tool poses tried on each (blade, tilt, roll);
- :mod:`.search`: IK and clearance of the candidates, vectorised over samples;
- :mod:`.reasons`: the reason codes and their priority, area summaries;
- :mod:`.reach_map`: the map of a whole target; :mod:`.picture`: its picture.
"""
