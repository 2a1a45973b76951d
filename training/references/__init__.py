"""Reference sets: seeded scenario splits (:mod:`.scenarios`), sets of DDP solutions solved in
parallel and resumably (:mod:`.sets`), and their checksummed index (:mod:`.index`)."""
