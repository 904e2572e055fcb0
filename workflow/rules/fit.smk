rule fit:
    input:
        allan="results/{session}/allan.parquet",
    output:
        noise="results/{session}/noise.json",
    log:
        "results/logs/fit/{session}.log",
    benchmark:
        "results/benchmarks/fit/{session}.tsv"
    conda:
        "../envs/allanflow.yaml"
    params:
        settings=settings_of,
    shell:
        "allanflow fit --allan {input.allan:q} --settings {params.settings:q}"
        " --noise {output.noise:q} 2> {log:q}"
