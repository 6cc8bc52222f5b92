"""gainfield.models"""
