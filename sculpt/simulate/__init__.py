"""Material-removal simulation: predict the carved clay from any stage's tool poses.

The paper sees the sculpted result only after hours of optimisation (Section
8.1, second open problem). This package predicts it in seconds: the stock
(:mod:`.stock`, Section 6.1) on a narrow-band voxel grid (:mod:`.grid`), the
region swept by the wire loop removed from it (:mod:`.sweep`), the carved
surface by marching cubes (:mod:`.mesh_out`), fidelity figures against the
target including the seam aggregation of tool entries and exits (Section
3.2, :mod:`.fidelity`), and a picture (:mod:`.preview`).
"""

from ..geometry.grid import EMPTY, SOLID, BrickGrid
from ..geometry.stock import build_stock
from .simulation import DEFAULTS, Simulation, carve
