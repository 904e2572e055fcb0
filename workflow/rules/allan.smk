rule allan:
    input:
        trimmed="results/{session}/trimmed.parquet",
        qc="results/{session}/qc.json",
    output:
        allan="results/{session}/allan.parquet",
        kinds=expand("results/{{session}}/allan_{kind}.parquet", kind=KINDS),
    log:
        "results/logs/allan/{session}.log",
    benchmark:
        "results/benchmarks/allan/{session}.tsv"
    group:
        "session"
    conda:
        "../envs/allanflow.yaml"
    threads: allan_threads
    params:
        settings=settings_for("allan"),
        code=CODE,
    shell:
        "allanflow allan --code={params.code} --trimmed={input.trimmed:q} --qc={input.qc:q} --settings={params.settings:q}"
        " --out={output.allan:q} --kinds-out {output.kinds:q} --threads={threads} 2> {log:q}"
