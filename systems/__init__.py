"""gainfield.systems"""
