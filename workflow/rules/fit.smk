rule fit:
    input:
        allan="results/{session}/allan.parquet",
        qc="results/{session}/qc.json",
        trimmed="results/{session}/trimmed.parquet",
        # with theo1 in allan.kinds, its rows beyond the last OADEV tau join the fit (none: an empty list,
        # given to the command as --theo1='')
        theo1=THEO1_TABLE,
    output:
        noise="results/{session}/noise.json",
    log:
        "results/logs/fit/{session}.log",
    benchmark:
        "results/benchmarks/fit/{session}.tsv"
    group:
        "session"
    conda:
        "../envs/allanflow.yaml"
    params:
        settings=settings_for("fit"),
        code=CODE,
    shell:
        "allanflow fit --code={params.code} --allan={input.allan:q} --qc={input.qc:q} --settings={params.settings:q}"
        " --trimmed={input.trimmed:q} --theo1={input.theo1:q}"
        " --noise={output.noise:q} 2> {log:q}"
