"""crowdsim-bench: :mod:`.suite` (the suites and their recordings), :mod:`.methods` (the rows and their detections),
:mod:`.scoring` (ground truth, scores, intervals), :mod:`.outputs` (the printout and the files) and :mod:`.cli`
(the command line and the run), each importing only those before it."""
