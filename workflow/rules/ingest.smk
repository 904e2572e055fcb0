rule ingest:
    input:
        raw=raw_file,
    output:
        samples="results/{session}/samples.parquet",
        rejects="results/{session}/rejects.csv",
    log:
        "results/logs/ingest/{session}.log",
    benchmark:
        "results/benchmarks/ingest/{session}.tsv"
    group:
        "session"
    conda:
        "../envs/allanflow.yaml"
    params:
        settings=settings_for("ingest"),
        code=CODE,
    shell:
        "allanflow ingest --code={params.code} --raw={input.raw:q} --settings={params.settings:q}"
        " --samples={output.samples:q} --rejects={output.rejects:q} 2> {log:q}"
