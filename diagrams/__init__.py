"""gainfield.diagrams"""
