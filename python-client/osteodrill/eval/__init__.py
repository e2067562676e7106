"""Tools over the envs: seeded evaluation (:mod:`.evaluation`), the FeedControl baselines
(:mod:`.baselines`), the breakthrough-detector benchmark (:mod:`.detectors`), its tables
(:mod:`.tables`), detector datasets (:mod:`.datasets`), the validation report
(:mod:`.validation`), records files and the built-in detectors' names (:mod:`.records`) and
recorded episodes replayed (:mod:`.replay`)."""
