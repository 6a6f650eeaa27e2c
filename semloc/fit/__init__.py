"""``semloc fit|validate|test|predict``: Lightning's CLI over any semloc task, with the
shared datamodule, one-line errors and a resumable stop on SIGTERM / SIGINT.

The top of the training side: it builds on the tasks (:mod:`semloc.tasks`) and the
callbacks (:mod:`semloc.callbacks`), and is imported by the command line and the
pipeline's training stages."""
