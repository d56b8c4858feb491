"""Which of the paper's findings survive its unstated choices (``jcount multiverse``):
universes of calibration knobs (``spec``), each gated on the preconditions alone, the
admissible ones running Studies 1-3, each finding judged in every universe by a rule the
file states (``findings.effects``) and drawn as a specification curve
(``findings.curve``)."""
