rule report:
    input:
        samples="results/{session}/samples.parquet",
        rejects="results/{session}/rejects.csv",
        qc="results/{session}/qc.json",
        allan="results/{session}/allan.parquet",
        noise="results/{session}/noise.json",
    output:
        html=report(
            "results/{session}/report.html",
            caption="../report/session.rst",
            category="Sessions",
            labels={"session": "{session}", "page": "session report"},
        ),
    log:
        "results/logs/report/{session}.log",
    benchmark:
        "results/benchmarks/report/{session}.tsv"
    group:
        "session"
    conda:
        "../envs/allanflow.yaml"
    params:
        settings=settings_for("report"),
        code=CODE,
    shell:
        "allanflow report --code={params.code} --settings={params.settings:q} --samples={input.samples:q}"
        " --rejects={input.rejects:q} --qc={input.qc:q} --allan={input.allan:q}"
        " --noise={input.noise:q} --out={output.html:q} 2> {log:q}"
