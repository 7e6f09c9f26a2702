"""Sources shipped inside the exported FMUs (read as text by nwmr_cosim.export.fmus, never
imported from here): ``slave.py`` is the pythonfmu slave template of the controller and
reference FMUs."""
