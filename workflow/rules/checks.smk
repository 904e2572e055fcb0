rule checks:
    input:
        samples="results/{session}/samples.parquet",
    output:
        checks="results/{session}/checks.json",
    log:
        "results/logs/checks/{session}.log",
    benchmark:
        "results/benchmarks/checks/{session}.tsv"
    group:
        "session"
    conda:
        "../envs/allanflow.yaml"
    params:
        settings=settings_for("checks"),
        code=CODE,
    shell:
        "allanflow checks --code={params.code} --samples={input.samples:q} --settings={params.settings:q}"
        " --out={output.checks:q} 2> {log:q}"
