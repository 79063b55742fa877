"""endoservo: markerless, vision-based hysteresis compensation for tendon-sheath robots.

Subpackages, one per stage of the loop (see ``DESIGN.md`` in the project docs):

``kinematics``
    Paper Eq. 1-6: joint angle <-> wire lengths <-> motor positions.
``plant``
    Tendon-sheath physics (capstan friction), motors, encoder, Bouc-Wen, fitting.
``scene``
    The MuJoCo instrument, the CAD renderer and the endoscope-camera renderer.
``experiments``
    Trajectories and metrics.
``cli``
    The ``endoservo`` command.

Importing the package caps ATen's and oneDNN's CPU kernels at AVX2 where the CPU has it
(:func:`endoservo.numerics.pin_cpu_kernels`), so that AVX2 and AVX-512 machines train
and estimate with kernels of one width; variables the user has set are left alone.
"""

from endoservo.numerics import pin_cpu_kernels

__version__ = "0.1.0"

pin_cpu_kernels()
