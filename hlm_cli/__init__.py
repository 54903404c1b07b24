"""The command line, above every other package: ``hlm-check`` (:mod:`hlm_cli.check`) and
``hlm-train`` (:mod:`hlm_cli.train`). Commands only parse, call the libraries and render their
results; shared argument types and the usage error are in :mod:`hlm_cli.common`."""
