"""``fibercouple serve``: a read-only live web page over run folders, hold sessions, studies and commissionings.

:mod:`~fibercouple.serve.files` reads a folder's files as untrusted input, :mod:`~fibercouple.serve.catalog` finds
and summarises the entries, :mod:`~fibercouple.serve.details` builds one entry's page, :mod:`~fibercouple.serve.app`
is the web application and :mod:`~fibercouple.serve.server` runs it. This layer reads files only: it imports no
other layer's internals and nothing that moves the table.
"""
