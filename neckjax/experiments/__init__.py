"""Experiments: the experiment-file reader (:mod:`.files`), the named catalog (:mod:`.catalog`),
corridors (:mod:`.corridor`) and signal conditioning (:mod:`.signal`)."""
