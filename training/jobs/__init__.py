"""Plumbing shared by the long jobs (reference sets, the DDP suite, training, evaluation):
:mod:`.parallel` runs tasks on a process pool or a Ray cluster, :mod:`.files` writes files
atomically and locks output folders, :mod:`.interrupt` turns ``SIGTERM`` into an exception
that unwinds like ``Ctrl-C``."""
