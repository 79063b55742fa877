"""endoservo: markerless, vision-based hysteresis compensation for tendon-sheath robots.

Subpackages, one per stage of the loop (see ``DESIGN.md`` in the project docs):

``kinematics``
    Paper Eq. 1-6: joint angle <-> wire lengths <-> motor positions.
``plant``
    Tendon-sheath physics (capstan friction), motors, encoder, Bouc-Wen, fitting.
``scene``
    The MuJoCo instrument, the CAD renderer and the endoscope-camera renderer.
``vision``
    The paper's classical segmentation.
``dataset``
    The X^b / X^r database of paper Table I.
``embedding``
    The siamese CNN, its contrastive loss, training and checkpoints.
``retrieval``
    The feature index: k-d tree, brute force or FAISS.
``estimation``
    The four-network pose estimator: image -> (θ̂1, θ̂2, confidence).
``control``
    The multi-rate PID compensator and the feed-forward baselines.
``experiments``
    Trajectories, the closed-loop runner, metrics, Table II, Fig. 7, the run directory.
``plots``, ``report``
    Figures and the report, drawn from the experiments' results.
``jobs``
    The experiments composed with their figures: ``endoservo run``'s main job and others.
``cli``
    The ``endoservo`` command: it checks its input, calls the jobs and prints.

Importing the package caps ATen's and oneDNN's CPU kernels at AVX2 where the CPU has it
(:func:`endoservo.numerics.pin_cpu_kernels`), so that AVX2 and AVX-512 machines train
and estimate with kernels of one width; variables the user has set are left alone.
"""

from endoservo.numerics import pin_cpu_kernels

__version__ = "0.1.0"

pin_cpu_kernels()
