"""The paper's study: the three experiments x four controllers (`paper`), one user scenario
(`run`), metrics.json and report.md, the figures."""
