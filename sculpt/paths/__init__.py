"""Initial toolpaths of every patch (Sections 4.3, 6.1, 7.1).

Modules by topic, all on plain arrays (``V`` (n, 3) metres, ``F`` (m, 3)
int, face ids of a patch, boundary loop vertex ids):

- :mod:`.laplacian` cotangent Laplacian, lumped mass, per-face gradients, sub-meshes
- :mod:`.harmonic` the Dirichlet solve of eq. (1)
- :mod:`.boundary` cutting points, automatic corners, boundary values
- :mod:`.isolines` marching triangles, chaining, arc-length resampling, level choice
- :mod:`.order` cutting order and direction (zigzag / one-way)
- :mod:`.patch` one patch in its own numbering, and the paths a style makes on it
- :mod:`.levels` long paths along the levels of a field, spaced by overlap
- :mod:`.strokes` Poisson-disk centres and geodesic-straight short strokes
- :mod:`.trace` straightest geodesics, walked face by face
- :mod:`.offset` true offset layers of the target (roughing)
- :mod:`.styles` one module per style, registered by name: isoline, contour, stipple, short-stroke, rough
- :mod:`.job` all patches of a job: settings in, toolpath arrays and a report out
- :mod:`.coverage` coverage and neighbour overlap measures
"""

from .laplacian import cotangent_laplacian, face_gradient, lumped_mass, submesh  # noqa: F401
from .harmonic import HarmonicSolver, harmonic_field  # noqa: F401
