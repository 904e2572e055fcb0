rule export:
    input:
        noise="results/{session}/noise.json",
        qc="results/{session}/qc.json",
    output:
        kalibr="results/{session}/kalibr_imu.yaml",
        openvins="results/{session}/openvins_imu.yaml",
        vins="results/{session}/vins_imu.yaml",
        orbslam3="results/{session}/orbslam3_imu.yaml",
        discrete="results/{session}/discrete_noise.json",
    log:
        "results/logs/export/{session}.log",
    benchmark:
        "results/benchmarks/export/{session}.tsv"
    group:
        "session"
    conda:
        "../envs/allanflow.yaml"
    params:
        settings=settings_for("export"),
        code=CODE,
        folder=lambda wildcards: f"results/{wildcards.session}",
    shell:
        "allanflow export --code={params.code} --noise={input.noise:q} --qc={input.qc:q} --settings={params.settings:q}"
        " --out-dir={params.folder:q} 2> {log:q}"
