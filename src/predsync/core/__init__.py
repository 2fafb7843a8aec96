"""The base layer: what every other layer shares and nothing above it.

``errors`` (one-line input errors), ``vocabulary`` (every named choice), ``validation``
(checked conversions of input), ``fileio`` (checked, atomic output), ``signals`` (stopping
signals as exceptions), ``limits`` (memory checks before allocating), ``progress`` (progress
of long loops), ``text`` (table cells and fixed-width tables), ``templates`` (the jinja2
environment of every HTML template). Nothing here imports another layer of predsync.
"""
