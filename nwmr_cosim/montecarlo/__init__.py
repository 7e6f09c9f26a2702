"""Monte Carlo robustness studies on dask: configuration, execution, the resumable results
store, the summary, and bounded waits on clusters."""
