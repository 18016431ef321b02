"""The application: the ``hetsim`` command line, the runner behind ``hetsim run``, the
progress bar, graph drawing, output folders and interrupts."""
