"""Everything a person looks at: report.md/report.json with the Section 4.1 plots, failure
galleries, the pipeline's report and the image panels logged to TensorBoard."""
