rule trim:
    input:
        samples="results/{session}/samples.parquet",
        checks="results/{session}/checks.json",
    output:
        trimmed="results/{session}/trimmed.parquet",
        qc="results/{session}/qc.json",
    log:
        "results/logs/trim/{session}.log",
    benchmark:
        "results/benchmarks/trim/{session}.tsv"
    group:
        "session"
    conda:
        "../envs/allanflow.yaml"
    params:
        settings=settings_for("trim"),
        code=CODE,
    shell:
        "allanflow trim --code={params.code} --samples={input.samples:q} --checks={input.checks:q}"
        " --settings={params.settings:q} --trimmed={output.trimmed:q} --qc={output.qc:q} 2> {log:q}"
