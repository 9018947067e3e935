"""The cooperative graph, live in the Foxglove app: a bridge node on the Foxglove SDK
(:mod:`coop_foxglove.bridge`, executable ``foxglove_bridge``) and a layout for the
app (:func:`coop_foxglove.layout.layout_file`).  The settings
(:mod:`coop_foxglove.config`), the schemas (:mod:`coop_foxglove.schemas`), the
parameter values (:mod:`coop_foxglove.values`) and the log times
(:mod:`coop_foxglove.timeline`) are plain Python."""
