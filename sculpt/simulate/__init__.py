"""Material-removal simulation: predict the carved clay from any stage's tool poses.

The paper sees the sculpted result only after hours of optimisation (Section
8.1, second open problem). This package predicts it in seconds on the clay
model of :mod:`sculpt.geometry` that paths, optimise and export share: the stock
(:mod:`sculpt.geometry.stock`, Section 6.1) on a narrow-band voxel grid
(:mod:`sculpt.geometry.grid`), the region swept by the wire loop removed from it
(:mod:`.sweep`), the carved surface by marching cubes
(:mod:`sculpt.geometry.mesh_out`), fidelity figures against the target including
the seam aggregation of tool entries and exits (Section 3.2, :mod:`.fidelity`),
and a picture (:mod:`.preview`), whose third panel can show the cut speed
against the window instead of the deviation (:mod:`.cut_speed`).
"""

from .simulation import DEFAULTS, Simulation, carve
