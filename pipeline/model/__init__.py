"""The paper's system model (Sec. II-III), pure numpy: no solver, file or logging imports."""
