"""Matplotlib figures (Agg backend): the pose scatter of Fig. 7 (:mod:`.pose`), the
hysteresis loops of Fig. 8 (:mod:`.fig8`) and single-trial loop plots (:mod:`.loops`)."""
