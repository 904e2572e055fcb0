localrules:
    compare_inputs,


rule compare_inputs:
    # The comparison's inputs and labels as one file: its command line stays short for any number of
    # sessions; a label change reruns only the comparison (params).
    output:
        inputs="results/comparison/inputs.json",
    log:
        "results/logs/compare/inputs.log",
    benchmark:
        "results/benchmarks/compare/inputs.tsv"
    params:
        sessions=comparison_inputs(),
    run:
        from allanflow.files import write_json

        write_json(output.inputs, {"sessions": params.sessions})


rule compare:
    input:
        inputs="results/comparison/inputs.json",
        qc=session_files("qc.json"),
        noise=session_files("noise.json"),
        allan=session_files("allan.parquet"),
    output:
        html=report(
            "results/comparison/report.html",
            caption="../report/comparison.rst",
            category="Comparison",
            labels={"page": "comparison"},
        ),
        csv=report(
            "results/comparison/noise_table.csv",
            caption="../report/noise_table.rst",
            category="Comparison",
            labels={"page": "noise table"},
        ),
    log:
        "results/logs/compare/comparison.log",
    benchmark:
        "results/benchmarks/compare/comparison.tsv"
    conda:
        "../envs/allanflow.yaml"
    params:
        code=CODE,
    shell:
        "allanflow compare --code={params.code} --inputs={input.inputs:q} --html={output.html:q} --csv={output.csv:q} 2> {log:q}"
