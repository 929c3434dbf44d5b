"""``make bench``: every benchmark, results printed as JSON (copy them into docs/benchmarks.md with the command)."""

from benchmarks import env_speed, train_speed

if __name__ == "__main__":
    env_speed.main([])
    train_speed.main([])
