# allanflow: noise characterisation of MEMS accelerometers and gyros from static recordings.
# Table of contents: the config is validated before any rule exists; one file per stage.
# Run as `snakemake --cores 2`: the workflow profile profiles/default (keep-going, rerun-incomplete,
# memory per stage) is found beside this file.
from snakemake.utils import min_version

min_version("9.0")


include: "workflow/rules/config.smk"


configfile: "config.yaml"


include: "workflow/rules/common.smk"
include: "workflow/rules/ingest.smk"
include: "workflow/rules/checks.smk"
include: "workflow/rules/trim.smk"
include: "workflow/rules/allan.smk"
include: "workflow/rules/fit.smk"
include: "workflow/rules/export.smk"
include: "workflow/rules/report.smk"
include: "workflow/rules/compare.smk"
include: "workflow/rules/scheduler.smk"
include: "workflow/rules/worker.smk"
include: "workflow/rules/summary.smk"


rule all:
    default_target: True
    input:
        get_final_output(),
