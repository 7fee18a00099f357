"""UDS diagnostics (ISO 14229 over ISO-TP): DTC codes and status (`hil.diag.dtc`), ISO-TP links
fed by whoever reads the bus (`hil.diag.transport`), a udsoncan client on them (`hil.diag.client`).

The package itself stays light (a profile loader reads DTC codes through `hil.diag.dtc`
without loading udsoncan or can-isotp).
"""

import logging

DEFAULT_TIMEOUT = 2.0  # s to wait for each UDS answer

logging.getLogger("hil.diag").addHandler(logging.NullHandler())  # a library's loggers print nothing unasked
