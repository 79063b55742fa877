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
"""

__version__ = "0.1.0"
