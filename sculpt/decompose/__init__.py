"""Decomposition of the target surface into patches grown from strokes (paper Section 4.2, Fig. 8).

The sculptor draws strokes on the surface; each group of strokes seeds one
patch. The steps, each a function here:

1. :func:`.strokes.snap_strokes` -- every stroke point (mesh coordinates, mapped to the
   workpiece frame) is moved to its closest surface point; a point farther
   than ``snap_tolerance_mm`` is refused, naming stroke and point.
2. :func:`.strokes.densify_strokes` -- each stroke segment is sampled every half mean
   edge length and the samples are snapped again, so the stroke follows the
   surface and (nearly) every face it crosses holds a sample; where a chord
   leaves the surface across a gap, the gap is bridged along mesh edges.
3. :func:`.strokes.group_strokes` -- strokes with the same ``patch`` name form one
   group, and so do strokes that *touch*: two strokes touch when some samples
   of the two are within one mean edge length of each other (they then share
   or neighbour a triangle, which is the finest contact the mesh can
   resolve). Touching strokes with two different names are refused.
4. :mod:`sculpt.geometry.geodesic` -- one distance field per group (Fig. 8 left).
5. :func:`.growth.grow_core_patches` -- the paper grows all patches at once with a
   priority queue keyed by these distances. Where the fields are geodesic
   distances the queue hands each face to the group that is nearest to it, so
   that is computed directly (argmin of the face's mean corner distance over
   the groups; the faces a stroke crosses keep its group), then repair what a
   queue would never produce: pieces of a label cut off from its strokes are
   given to the nearest connected patch by one multi-source Dijkstra over the
   face dual graph (``scipy.sparse.csgraph``, in C). Every face thus gets
   exactly one core label and each core patch is connected to its strokes
   (Fig. 8 middle). On the examples a literal heapq growth differs from this
   on at most 4 faces, all on seams (tests/test_decompose.py has it as an oracle).
6. :func:`.growth.overlap_patches` -- each patch grows ``overlap_rings`` rings of faces
   (a ring = all faces sharing a vertex with the set) across its seams
   (Fig. 8 right). A disk core whose overlap would stop being a disk (it
   wraps around a small hole of the mesh, or closes up) gets the most rings
   that keep it a disk, with a warning; ``patch_overlap_rings`` records it.
7. :func:`.graph.patch_topology` -- ordered boundary loops and the disk test (one
   boundary loop, Euler characteristic 1, no non-manifold edge) of each
   overlapped patch; init-paths needs disks.

No strokes: the whole mesh is one patch named ``"all"`` (distance field 0).

Modules: :mod:`.strokes` (steps 1-3), :mod:`.growth` (5, 6), :mod:`.graph`
(the mesh's connectivity and step 7), :mod:`.decomposition` (the steps in
order, and the arrays of patches.npz).
"""

from ..geometry.mesh import boundary_loops  # noqa: F401
from .decomposition import DESIGN_FIELDS, OPTIONAL_FIELDS, WHOLE_MESH, Decomposition, arrays_of, decompose  # noqa: F401
from .graph import MeshGraph, patch_topology  # noqa: F401
from .strokes import Strokes  # noqa: F401
