"""The tendon-sheath plant: physics kernels (:mod:`.physics`), the stateful plant
(:mod:`.tsm`), its configuration and profiles, the Bouc-Wen baseline, fitting to the
bench recordings (:mod:`.fit`, :mod:`.recordings`). Its benchmark is
:func:`endoservo.experiments.bench.run_plant_benchmark`."""
