"""The paper's analysis of a run: its statistics, report and figures, and the
robustness of its findings."""
