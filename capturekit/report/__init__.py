"""Reports of a run: tables, figures and the pages that hold them (``capturekit report``).

Pure presentation: takes columns read by ``capturekit.io`` (``run_data``) and images
rendered by the stage (``capturekit.stages.report``: ``build.ExternalViews``), returns
tables, matplotlib figures (Agg, no pyplot) and the HTML and Markdown text of the pages:
``build`` for one run, ``compare`` for two, ``step_figures`` for the pictures of the
paper's vision steps (Figs. 8–12).
"""
