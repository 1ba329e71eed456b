"""The record of a run in MLflow, one package that training and the sweep both import (and that
imports neither):

* :mod:`.store`: the tracking store (reachable or not, the process's one client of a URI, the
  experiment), the run a training opens on its own, its resume point and the reuse policy. An entry
  point (a job, the launch, the report) opens the client once and hands it to what it calls;
* :mod:`.identity`: what a config is (its hash, its code's and data's hashes, its cell and tags);
* :mod:`.tracking`: the cells' runs of a sweep (parent runs, a cell's run opened, reused, resumed or
  claimed, and how it ended).

The names a run writes and a report reads are :mod:`mtlpose.runs`'.
"""
