"""The report: ``report.html``, its figures and ``practice.md``, from an analysis folder.

It presents and never computes: it reads what :mod:`shaprl_ray.analysis` wrote (``summary.json``
through :func:`~shaprl_ray.analysis.summary.read_summary`, the SHAP values under ``shap/``), so
``shaprl report <dir>`` renders an analysis again without refitting, and never loads CatBoost,
scikit-learn or the training side (a test keeps it so).

- :mod:`~shaprl_ray.report.page`: the page, its one Jinja environment, and the practitioner's sections in it;
- :mod:`~shaprl_ray.report.findings`: the first screen's sentences and the report's number formats;
- :mod:`~shaprl_ray.report.figures`: the static figures, PNG and SVG (matplotlib);
- :mod:`~shaprl_ray.report.interactive`: the practitioner's interactive figures (Plotly);
- :mod:`~shaprl_ray.report.markdown`: the practitioner's tables in Markdown (``practice.md``, the README).

Two chart stacks, because each does what the other cannot here. The static figures must be files
(PNG embedded in the page, SVG for papers and print) and three of them are shap's own beeswarm and
waterfall plots, which only matplotlib draws; Plotly writes a PNG or SVG only through kaleido, a
bundled Chrome the lock does not carry. The practitioner's figures are read by filtering: on the
published data the tunability and ablation figures hold 36 traces each (4 algorithms x 8 contexts
and their mean), which the reader narrows with the section's selects and reads by hover; as
static images that is 36 panels a figure. Plotly's bundle (4.6 MiB) is inlined once, so the page
stays one file that opens offline.
"""
