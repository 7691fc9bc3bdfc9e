"""The applications built on the library: the waterfall study, EOS calibration, validation, the studies
(error against run time, stability), benchmarks and the multi-process sweep demo.  Nothing in the library
(``jaxsph`` outside ``apps`` and ``cli``) imports from here."""
