"""Reports of a run: tables, figures and the pages that hold them (``capturekit report``).

Pure presentation: takes columns read by ``capturekit.io`` and images rendered by the
stage (``capturekit.stages.report``), returns tables, matplotlib figures (Agg, no pyplot)
and the HTML and Markdown text of the pages.
"""
