from newton_go2.train.run import train
teachers = {"A2": "newton_go2/pretrained/A2_s0.pt", "B1": "newton_go2/pretrained/B1_s0.pt",
            "B2": "logs/B2/B2_s0", "C2": "logs/C2/C2_s0"}
r = train("MTL", 64, 150, seed=0, device="cpu", run_name="MTL_d_levels_cpu_smoke", distill_from=teachers,
          env_kwargs={"levels": list(range(10))}, note="CPU smoke: curriculum frozen, levels 0-9 spread, no schedule")
print(r)
