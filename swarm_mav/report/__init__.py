"""Outputs of every command: metrics (``metrics``, and the one metrics.json writer), figures
(``figures``), the HTML report of a flight record (``flight_report``, ``html``) and the what-if of a
replay (``whatif``)."""
