"""File formats read and written as plain records (`animgan.formats`): the bytes and grammar of a
format, nothing about what the data means.  Everything above imports from here; this package
imports only `animgan.core`.  An adapter (`animgan.adapters`) turns these records into takes."""
